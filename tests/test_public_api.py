"""The public API: ``import torchhoi`` alone gives what a first script needs, every public name is
documented and typed, one name per concept (the old names warn), records instead of bare tuples."""
import inspect
import re
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
import torch

import torchhoi

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ["torchhoi", "torchhoi.motion", "torchhoi.sim", "torchhoi.edit", "torchhoi.scenes", "torchhoi.viz",
            "torchhoi.rotations", "torchhoi.data"]


def _public_objects():
    """Every name in the packages' ``__all__`` (each object once) with its qualified name."""
    import importlib
    seen, out = set(), []
    for package in PACKAGES:
        module = importlib.import_module(package)
        for name in module.__all__:
            obj = getattr(module, name)
            if inspect.ismodule(obj) or id(obj) in seen or not callable(obj):
                continue
            seen.add(id(obj))
            out.append((f"{package}.{name}", obj))
    return out


def _members(cls):
    """A class's own public methods and properties, and ``__init__``."""
    for name, member in vars(cls).items():
        if name.startswith("_") and name != "__init__":
            continue
        if isinstance(member, (staticmethod, classmethod)):
            member = member.__func__
        if isinstance(member, property) or inspect.isfunction(member):
            yield name, member


def _doc_of(cls, name: str, member) -> str:
    if isinstance(member, property):  # (an override documented on a base class counts)
        return next((vars(k)[name].__doc__ or "" for k in cls.__mro__ if name in vars(k) and vars(k)[name].__doc__), "")
    return inspect.getdoc(getattr(cls, name)) or ""


def _missing_hints(fn, is_method: bool) -> list[str]:
    sig = inspect.signature(fn)
    out = [n for i, (n, p) in enumerate(sig.parameters.items())
           if not (is_method and i == 0 and n in ("self", "cls")) and p.annotation is inspect.Parameter.empty]
    if sig.return_annotation is inspect.Signature.empty and fn.__name__ != "__init__":
        out.append("return")
    return out


def test_every_public_name_has_a_docstring_and_type_hints():
    undocumented, untyped = [], []
    objects = _public_objects()
    assert len(objects) > 100
    for qual, obj in objects:
        if not (inspect.getdoc(obj) or "").strip():
            undocumented.append(qual)
        if inspect.isclass(obj):
            for name, member in _members(obj):
                if name != "__init__" and not _doc_of(obj, name, member).strip():
                    undocumented.append(f"{qual}.{name}")
                if inspect.isfunction(member):
                    untyped += [f"{qual}.{name}({p})" for p in _missing_hints(member, True)]
        elif inspect.isfunction(obj):
            untyped += [f"{qual}({p})" for p in _missing_hints(obj, False)]
    assert not undocumented, f"public names without a docstring: {undocumented}"
    assert not untyped, f"public signatures without type hints: {untyped}"


def test_every_public_name_is_in_the_api_reference():
    page = (ROOT / "docs" / "api.md").read_text()
    directives = re.findall(r"\.\. automodule:: ([\w.]+)\n((?:   :[\w-]+:.*\n)*)", page)
    members = {}
    for module, options in directives:
        listed = re.search(r":members:(.*)", options)
        if listed is not None:  # ":members:" alone documents all of the module's public names
            names = [n.strip() for n in listed.group(1).split(",") if n.strip()]
            members[module] = set(names) or None
    missing = [qual for qual, obj in _public_objects()
               if obj.__module__ not in members or (members[obj.__module__] is not None
                                                    and obj.__name__ not in members[obj.__module__])]
    assert not missing, f"public names docs/api.md does not document: {missing}"


def test_the_readme_first_script_runs_from_import_torchhoi_alone(tmp_path):
    text = (ROOT / "README.md").read_text()
    section = text.split("## A first script", 1)[1]
    block = re.search(r"```python\n(.*?)```", section, flags=re.S).group(1)
    imports = [line for line in block.splitlines() if line.startswith(("import ", "from "))]
    assert imports == ["import torchhoi"], imports
    run = subprocess.run([sys.executable, "-W", "error", "-c", block], cwd=tmp_path, capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr
    events, residuals = run.stdout.strip().splitlines()
    assert "('collider', 'head'" in events and float(re.search(r"'land': ([^}]+)}", residuals).group(1)) < 1e-9
    assert (tmp_path / "walker.bvh").exists() and (tmp_path / "scene.npz").exists()


def test_import_torchhoi_gives_the_subpackages_and_viz_lazily():
    code = ("import sys, torchhoi; assert 'pyvista' not in sys.modules; "
            "print(all(hasattr(torchhoi, n) for n in torchhoi.__all__ if n != 'viz')); "
            "print(torchhoi.motion.SplineMotion is torchhoi.SplineMotion, torchhoi.sim.Scene is torchhoi.Scene); "
            "torchhoi.viz; print('pyvista' in sys.modules)")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert run.stdout.split() == ["True", "True", "True", "True"]


def test_the_old_names_warn_and_still_work():
    from torchhoi import edit
    from torchhoi.edit import BallOnPart, Clearance, Collision, FootPlant, PartTarget
    with pytest.warns(DeprecationWarning, match="BallState is deprecated; use BallTarget"):
        assert edit.BallState is edit.BallTarget
    with pytest.warns(DeprecationWarning, match="PartState is deprecated; use PartTarget"):
        assert edit.PartState is PartTarget
    with pytest.warns(DeprecationWarning, match=r"offset=\.\.\.\) is deprecated; use part_offset"):
        assert PartTarget("p", character="c", joint="j", offset=[0, 0, 0.1], target=[0, 0, 0]).part_offset == [0, 0, 0.1]
    with pytest.warns(DeprecationWarning, match="use separation"):
        assert BallOnPart("b", ball="b", character="c", joint="j", offset=[0, 0.2, 0]).separation == [0, 0.2, 0]
    with pytest.warns(DeprecationWarning, match="use part_offset"):
        assert FootPlant("f", character="c", joint="j", offset=[0.1, 0, 0], times=[0.1],
                         target=[0, 0]).part_offset == [0.1, 0, 0]
    with pytest.warns(DeprecationWarning, match="use kind"):
        assert Collision("k", ball="b", other="ground", event_kind="plane").kind == "plane"
    with pytest.warns(DeprecationWarning, match="character=..., joint=..."):
        c = Clearance("c", ball="b", other="juggler:Head", start=0, end=1, distance=0.1)
    assert (c.other, c.character, c.joint) == ("", "juggler", "Head")
    with pytest.raises(ValueError, match="either another ball"):
        Clearance("c", ball="b", other="b2", character="juggler", joint="Head", start=0, end=1, distance=0.1)
    from torchhoi.motion import BodyPartState
    s = BodyPartState(*(torch.zeros(3),) * 4)
    with pytest.warns(DeprecationWarning, match="use .velocity"):
        assert s.linear_velocity is s.velocity


def test_sessions_written_with_the_old_names_load_without_warnings():
    from torchhoi.edit import from_spec
    old = [{"type": "BallState", "name": "a", "ball": "b", "time": 0.5, "target": [0, 1, 0], "quantity": "position",
            "axes": "xyz"},
           {"type": "PartState", "name": "p", "character": "c", "joint": "j", "offset": [0, 0, 0.1], "time": 0.5,
            "target": [0, 1, 0], "quantity": "position", "axes": "xyz"},
           {"type": "BallOnPart", "name": "o", "ball": "b", "character": "c", "joint": "j", "part_offset": [0, 0, 0],
            "time": 0.5, "offset": [0, 0.1, 0]},
           {"type": "Collision", "name": "k", "ball": "b", "other": "g", "occurrence": 0, "event_kind": "plane",
            "time": None},
           {"type": "Clearance", "name": "c", "ball": "b", "other": "c:Head", "start": 0.0, "end": 1.0,
            "distance": 0.1, "samples": 4},
           {"type": "FootPlant", "name": "f", "character": "c", "joint": "j", "offset": [0, 0, 0], "times": [0.1],
            "target": [0, 0]}]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        built = [from_spec(spec) for spec in old]
    assert [type(c).__name__ for c in built] == ["BallTarget", "PartTarget", "BallOnPart", "Collision", "Clearance",
                                                 "FootPlant"]
    assert built[1].part_offset == [0, 0, 0.1] and built[2].separation == [0, 0.1, 0] and built[3].kind == "plane"
    assert (built[4].character, built[4].joint) == ("c", "Head")
    assert [from_spec(c.spec()).spec() for c in built] == [c.spec() for c in built]  # the new names round trip


def test_events_carry_named_states_for_both_balls():
    scene = torchhoi.Scene(gravity=(0.0, 0.0, 0.0))
    scene.add_ball("a", torchhoi.Ball([0.0, 1.0, 0.0], [1.0, 0.0, 0.0], radius=0.1))
    scene.add_ball("b", torchhoi.Ball([1.0, 1.05, 0.0], [-0.5, 0.0, 0.0], radius=0.1))
    traj = torchhoi.simulate(scene, 1.0)
    e = next(e for e in traj.events if e.kind == "ball")
    assert isinstance(e.after, torchhoi.sim.EventState) and e.after.velocity is e.after[1]
    assert e.other_before is not None and e.other_after is not None
    # momentum is conserved through the impact (equal masses)
    torch.testing.assert_close(e.before.velocity + e.other_before.velocity, e.after.velocity + e.other_after.velocity,
                               atol=1e-12, rtol=0)
    plane = torchhoi.simulate(_dropped(), 1.0).events[0]
    assert plane.other_before is None and plane.after.position is plane.after[0]


def _dropped():
    scene = torchhoi.Scene()
    scene.add_ball("b", torchhoi.Ball([0.0, 1.0, 0.0], [0.0, 0.0, 0.0]))
    scene.add_plane("ground", torchhoi.Plane())
    return scene
