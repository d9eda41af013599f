"""Malformed BVH input: always torchhoi.BVHError, naming the line and what was expected."""
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import torchhoi

RAW = (Path(__file__).parent / "data" / "tiny.bvh").read_bytes().decode()  # mixed CRLF / LF
TINY = RAW.replace("\r\n", "\n")
LINES = TINY.split("\n")


def line_of(text: str) -> int:
    """1-based number of the first line of TINY that contains ``text``."""
    return next(i + 1 for i, l in enumerate(LINES) if text in l)


def edited(old: str, new: str, count: int = 1) -> str:
    assert old in TINY
    return TINY.replace(old, new, count)


CASES = {
    "truncated motion rows": (TINY[: TINY.rindex("0 0 0 0 0 0  9e1")], "file ends after 2 of the 3 motion rows",
                              None),
    "wrong number of values": (edited("1 2 3 90 -0.0 0  0 0 0  90", "1 2 3 90 -0.0 0  0 0  90"),
                               "expected 16 values in motion row 2, found 15", line_of("1 2 3 90")),
    "non-number in a row": (edited("1 2 3 90", "1 2 x3 90"), "expected a number in motion row 2, found 'x3'",
                            line_of("1 2 3 90")),
    "malformed number": (edited("1 2 3 90", "1 2 3.4.5 90"), "found '3.4.5'", line_of("1 2 3 90")),
    "nan": (edited("1 2 3 90", "1 2 nan 90"), "found 'nan'", line_of("1 2 3 90")),
    "overflowing number": (edited("1 2 3 90", "1 2 1e999 90"), "out of range", line_of("1 2 3 90")),
    "non-number in an OFFSET": (edited("OFFSET 0 1 0", "OFFSET 0 one 0"), "expected OFFSET y (a number), found 'one'",
                                line_of("OFFSET 0 1 0")),
    "unknown keyword": (edited("\t\tOFFSET 0 2 0", "\t\tOFFSETS 0 2 0"), "expected 'OFFSET', found 'OFFSETS'",
                        line_of("OFFSET 0 2 0")),
    "unknown keyword in a joint": (edited("\tJOINT c", "\tJOINTS c"),
                                   "expected JOINT, End Site or '}' inside joint 'root', found 'JOINTS'",
                                   line_of("JOINT c")),
    "missing closing brace": (edited("\t}\n}\nMOTION", "}\nMOTION"), "unbalanced braces: joint 'root' (line 2) is not closed before 'MOTION'; expected '}'",
                              line_of("MOTION") - 1),
    "extra closing brace": (edited("}\nMOTION", "}\n}\nMOTION"), "expected 'ROOT' or 'MOTION', found '}'",
                            line_of("MOTION")),
    "missing Frame Time": (edited("Frame Time: .5\n", ""), "expected 'Frame Time:', found '0'",
                           line_of("Frame Time")),
    "bad frame time": (edited("Frame Time: .5", "Frame Time: 0"), "frame time must be between 1e-06 and 3600 s",
                       line_of("Frame Time")),
    "denormal frame time": (edited("Frame Time: .5", "Frame Time: 1e-320"), "found 1e-320", line_of("Frame Time")),
    "frame time of days": (edited("Frame Time: .5", "Frame Time: 1e6"), "frame time must be between",
                           line_of("Frame Time")),
    "float frame count": (edited("Frames:\t3", "Frames:\t1e30"), "found '1e30'", line_of("Frames")),
    "missing Frames": (edited("Frames:\t3\n", ""), "expected 'Frames:', found 'Frame'", line_of("Frames")),
    "non-integer frame count": (edited("Frames:\t3", "Frames:\tthree"), "frame count", line_of("Frames")),
    "too many rows": (TINY + "0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0\n", "more motion rows than 'Frames: 3'",
                      len(LINES)),
    "empty file": ("", "empty file; expected 'HIERARCHY'", 1),
    "whitespace only": (" \r\n\t\n", "empty file", 1),
    "no HIERARCHY": (edited("HIERARCHY", "HIERARCHIES"), "expected 'HIERARCHY', found 'HIERARCHIES'", 1),
    "unknown channel": (edited("CHANNELS 1 Xrotation", "CHANNELS 1 Wrotation"),
                        "unknown channel 'Wrotation' (channel 1 of 1)", line_of("CHANNELS 1 Xrotation")),
    "channel count too large": (edited("CHANNELS 1 Xrotation", "CHANNELS 2 Xrotation"),
                                "unknown channel 'End' (channel 2 of 2)", line_of("End Site")),
    "channel count not a number": (edited("CHANNELS 1 Xrotation", "CHANNELS one Xrotation"),
                                   "the number of channels (an integer)", line_of("CHANNELS 1 Xrotation")),
    "duplicate joint name": (edited("JOINT c", "JOINT a"), "joint name 'a' already used on line 6",
                             line_of("JOINT c")),
    "missing joint name": (edited("JOINT c", "JOINT"), "expected a joint name after JOINT", line_of("JOINT c")),
    "hierarchy cut short": (TINY[: TINY.index("\tJOINT c")], "unexpected end of file", None),
}


@pytest.mark.parametrize("case", CASES, ids=list(CASES))
def test_malformed_file_names_line_and_expectation(case):
    text, message, line = CASES[case]
    with pytest.raises(torchhoi.BVHError) as info:
        torchhoi.parse_bvh(text, source="bad.bvh")
    err = info.value
    assert isinstance(err, ValueError)
    assert message in str(err)
    if line is not None:
        assert err.line == line
        assert str(err).startswith(f"bad.bvh:{line}: ")
    else:
        assert err.line is not None


def test_line_numbers_count_crlf_and_lf_alike():
    bad = RAW.replace("CHANNELS 1 Xrotation", "CHANNELS 1 Wrotation")
    with pytest.raises(torchhoi.BVHError) as info:
        torchhoi.parse_bvh(bad)
    assert info.value.line == line_of("CHANNELS 1 Xrotation")


def test_read_bvh_names_the_path_and_rejects_binary(tmp_path):
    p = tmp_path / "broken.bvh"
    p.write_bytes(TINY.encode()[:200] + b"\xff\xfe" + TINY.encode()[200:])
    with pytest.raises(torchhoi.BVHError, match=r"broken\.bvh:\d+: not UTF-8"):
        torchhoi.read_bvh(p)
    p.write_bytes(b"")
    with pytest.raises(torchhoi.BVHError, match=r"broken\.bvh:1: empty file"):
        torchhoi.read_bvh(p)
    with pytest.raises(FileNotFoundError):
        torchhoi.read_bvh(tmp_path / "missing.bvh")


def test_a_frame_count_without_channels_is_refused_not_allocated():
    text = ("HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 0\nEnd Site\n{\nOFFSET 0 1 0\n}\n}\nMOTION\n"
            "Frames: 200000000\nFrame Time: 0.01\n")  # 70 bytes that announced 200 million frames
    with pytest.raises(torchhoi.BVHError, match="'Frames: 200000000' but the hierarchy has no channels") as info:
        torchhoi.parse_bvh(text)
    assert info.value.line == 12
    _, clip = torchhoi.parse_bvh(text.replace("200000000", "1"))  # one static frame is a pose
    assert clip.dofs.shape == (1, 0)


def test_values_that_overflow_once_scaled_are_refused_with_their_line():
    with pytest.raises(torchhoi.BVHError, match="value '1e307' in motion row 2 times scale 100 is out of range") as info:
        torchhoi.parse_bvh(edited("1 2 3 90", "1 2 1e307 90"), scale=100.0)
    assert info.value.line == line_of("1 2 3 90")
    with pytest.raises(torchhoi.BVHError, match=r"offset \(0.0, 1e\+307, 0.0\) times scale 100") as info:
        torchhoi.parse_bvh(edited("OFFSET 0 1 0", "OFFSET 0 1e307 0"), scale=100.0)
    assert info.value.line == line_of("OFFSET 0 1 0")
    with pytest.raises(torchhoi.BVHError, match="end site offset") as info:
        torchhoi.parse_bvh(edited("OFFSET .5 0 0", "OFFSET 1e307 0 0"), scale=100.0)
    assert info.value.line == line_of("OFFSET .5 0 0")
    torchhoi.parse_bvh(edited("1 2 3 90", "1 2 1e307 90"))  # unscaled it is a (large) finite value


def test_a_deep_chain_is_set_up_level_by_level():
    # 8,000 joints in one chain: each its own level (the grouping by level is one pass over the
    # joints; it was a pass per level, quadratic: ~6 s for 10,000 joints, 0.4 s now: a benchmark's
    # business, not this test's)
    n = 8000
    lines = ["HIERARCHY", "ROOT j0", "{", "OFFSET 0 0 0", "CHANNELS 1 Zrotation"]
    for i in range(1, n):
        lines += [f"JOINT j{i}", "{", "OFFSET 0 1 0", "CHANNELS 1 Zrotation"]
    lines += ["End Site", "{", "OFFSET 0 1 0", "}"] + ["}"] * n + ["MOTION", "Frames: 1", "Frame Time: 0.01",
                                                                 " ".join(["0"] * n)]
    skeleton, clip = torchhoi.parse_bvh("\n".join(lines))
    assert skeleton.n_joints == n and skeleton._n_levels == n
    assert skeleton._level_bounds[:3] == [(0, 1), (1, 2), (2, 3)] and skeleton._level_bounds[-1] == (n - 1, n)
    assert clip.dofs.shape == (1, n)


def test_deep_nesting_is_an_error_not_a_crash():
    deep = "HIERARCHY\n" + "".join(f"{'ROOT' if i == 0 else 'JOINT'} j{i}\n{{\nOFFSET 0 0 0\n" for i in range(5000))
    with pytest.raises(torchhoi.BVHError, match="unexpected end of file"):
        torchhoi.parse_bvh(deep)


# Random edits of a valid file: the reader either succeeds or raises BVHError; nothing else, no hang.
PIECES = ["{", "}", "ROOT", "JOINT", "End", "Site", "OFFSET", "CHANNELS", "MOTION", "Frames:", "Frame", "Time:",
          "Xrotation", "Yposition", "3", "6", "-1", ".5", "1e5", "1e999", "-0.0", "nan", "x", "\n", "\r", "\r\n",
          "\t", " ", "\x00", "\u00e9", "-", "e", ":"]


@st.composite
def mutated(draw):
    text = TINY
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["delete", "insert", "replace", "truncate", "swap_lines", "dup_line"]))
        i = draw(st.integers(0, len(text)))
        if kind == "delete":
            text = text[:i] + text[i + draw(st.integers(1, 40)):]
        elif kind == "insert":
            piece = draw(st.one_of(st.sampled_from(PIECES), st.text(max_size=8)))
            text = text[:i] + piece + text[i:]
        elif kind == "replace" and i < len(text):
            text = text[:i] + draw(st.sampled_from(PIECES)) + text[i + 1:]
        elif kind == "truncate":
            text = text[:i]
        else:
            lines = text.split("\n")
            a, b = draw(st.integers(0, len(lines) - 1)), draw(st.integers(0, len(lines) - 1))
            if kind == "swap_lines":
                lines[a], lines[b] = lines[b], lines[a]
            else:
                lines.insert(a, lines[b])
            text = "\n".join(lines)
    return text


@settings(max_examples=400, deadline=2000, suppress_health_check=[HealthCheck.too_slow])
@given(mutated())
def test_random_mutations_raise_only_bvh_error(text):
    try:
        skel, clip = torchhoi.parse_bvh(text)
    except torchhoi.BVHError as err:
        assert err.line is None or err.line >= 1
        return
    # whatever parsed is consistent
    assert clip.dofs.shape == (clip.n_frames, skel.n_dofs)
    skel.forward_kinematics(clip.dofs)


@settings(max_examples=100, deadline=2000)
@given(st.binary(max_size=300))
def test_random_bytes_raise_only_bvh_error(tmp_path_factory, blob):
    p = tmp_path_factory.mktemp("fuzz") / "f.bvh"
    p.write_bytes(b"HIERARCHY\nROOT r\n{\n" + blob)
    try:
        torchhoi.read_bvh(p)
    except torchhoi.BVHError:
        pass
