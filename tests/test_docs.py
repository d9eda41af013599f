"""Code in the README and the docs runs: every ```python block that is marked runnable."""
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def python_blocks(path: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", path.read_text(), flags=re.S)


def test_readme_example_runs(tmp_path, monkeypatch):
    blocks = [b for b in python_blocks(ROOT / "README.md") if "walk_copy.bvh" in b]
    assert len(blocks) == 1, "the README shows the BVH foundation in one python block"
    monkeypatch.chdir(tmp_path)  # the example writes walk_copy.bvh
    namespace: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), namespace)
    assert (tmp_path / "walk_copy.bvh").exists()
    assert namespace["frames"].positions.shape == (299, 31, 3)


def test_motion_docs_body_part_example_runs():
    import torch

    import torchhoi
    from torchhoi.motion import BodyPart, SplineMotion, body_part_states

    blocks = [b for b in python_blocks(ROOT / "docs" / "motion.md") if "BodyPart.on(motion" in b]
    assert len(blocks) == 1
    skel, clip = torchhoi.read_bvh(torchhoi.data.path("cmu_02_02_walk.bvh"), scale=torchhoi.CMU_UNIT,
                                   drop_first_frame=True)
    motion = SplineMotion.fit(skel, clip)
    namespace = {"BodyPart": BodyPart, "motion": motion, "body_part_states": body_part_states,
                 "t": torch.linspace(0.2, 1.0, 5, dtype=torch.float64), "foot": BodyPart.on(motion, "LeftFoot")}
    exec(compile(blocks[0], "docs/motion.md", "exec"), namespace)
    assert namespace["s"].position.shape == (5, 3) and len(namespace["states"]) == 3


def test_readme_viewer_example_builds_the_viewer(monkeypatch):
    import torchhoi.viz as viz

    blocks = [b for b in python_blocks(ROOT / "README.md") if "Viewer(" in b]
    assert len(blocks) == 1
    shown = []
    monkeypatch.setattr(viz.Viewer, "show", lambda self, **kw: shown.append(self))
    original = viz.Viewer.__init__

    def off_screen(self, editor, **kw):
        original(self, editor, off_screen=True, **kw)

    monkeypatch.setattr(viz.Viewer, "__init__", off_screen)
    exec(compile(blocks[0], "README.md", "exec"), {})
    assert len(shown) == 1 and shown[0].scene.balls
    shown[0].close()


DOCS = ROOT / "docs"


def test_tutorial_runs():
    """Every block of the tutorial, top to bottom, in one namespace (its asserts are the checks)."""
    blocks = python_blocks(DOCS / "tutorial.md")
    assert len(blocks) >= 4
    namespace: dict = {}
    for i, block in enumerate(blocks):
        exec(compile(block, f"docs/tutorial.md block {i}", "exec"), namespace)
    assert [e.kind for e in namespace["editor"].trajectory().events] == ["release", "catch", "release"]


def test_every_docs_snippet_compiles_and_its_imports_resolve():
    """Reference pages show API overviews with placeholders (``motion``, ``t_end``); each block
    must still be valid Python whose import lines run."""
    pages = sorted(DOCS.glob("*.md"))
    assert len(pages) >= 8
    checked = 0
    for page in pages:
        for i, block in enumerate(python_blocks(page)):
            compile(block, f"{page.name} block {i}", "exec")
            imports = "\n".join(line for line in block.splitlines() if line.startswith(("import ", "from ")))
            exec(compile(imports, f"{page.name} block {i} imports", "exec"), {})
            checked += 1
    assert checked >= 8


def test_sphinx_builds_without_warnings(tmp_path):
    import subprocess
    import sys

    result = subprocess.run([sys.executable, "-m", "sphinx", "-E", "-W", "--keep-going", "-q", "-b", "html",
                             str(DOCS), str(tmp_path / "html")], capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    page = (tmp_path / "html" / "scenes.html").read_text()
    assert "_images/juggling.png" in page or "juggling.png" in page
    assert (tmp_path / "html" / "api.html").read_text().count("class=\"sig") > 20  # the reference has entries
