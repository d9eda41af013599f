import os
from pathlib import Path

import pytest
import torch

torch.set_num_threads(1)

DATA = Path(__file__).parent / "data"


@pytest.fixture
def tiny_bvh() -> Path:
    return DATA / "tiny.bvh"


def extra_mocap_files() -> list[Path]:
    """BVH files named by ``TORCHHOI_EXTRA_BVH_DIR`` (e.g. the project's shared mocap folder);
    none when it is unset, so the default suite depends on nothing outside the repository."""
    folder = os.environ.get("TORCHHOI_EXTRA_BVH_DIR")
    return sorted(Path(folder).glob("*.bvh")) if folder else []
