"""A motion file cut short or damaged is refused in one line naming the frames it promised and
the frames it holds (issue 12: a C3D cut in half played 65 of 133 frames with exit 0), and a C3D
that would crash ezc3d never reaches it."""

from __future__ import annotations

import struct

import pytest

from nsa.errors import InputError
from nsa.io.c3dcheck import check_c3d
from nsa.io.mocap import Motion, read_motion, write_motion
from nsa.markers import MARKER_NAMES


@pytest.fixture
def motion(rng) -> Motion:
    return Motion(MARKER_NAMES, rng.normal(scale=40.0, size=(133, 30, 3)), 60.0)


def test_a_c3d_cut_in_half(tmp_path, motion) -> None:
    full = write_motion(tmp_path / "full.c3d", motion)
    assert read_motion(full).n_frames == 133 and check_c3d(full).frames == 133
    half = tmp_path / "half.c3d"
    half.write_bytes(full.read_bytes()[: full.stat().st_size // 2])
    with pytest.raises(InputError, match=r"half.c3d: frames: truncated C3D: the header promises 133 "
                                         r"frames but the file holds 65"):
        read_motion(half)


@pytest.mark.parametrize("ext, what", [(".tsv", "NO_OF_FRAMES is 133"), (".csv", "'# frames: 133'")])
def test_text_formats_cut_at_a_line_end(tmp_path, motion, ext, what) -> None:
    full = write_motion(tmp_path / f"full{ext}", motion)
    assert read_motion(full).n_frames == 133
    lines = full.read_text().splitlines(keepends=True)
    cut = tmp_path / f"cut{ext}"
    cut.write_text("".join(lines[:-50]))
    with pytest.raises(InputError, match=f"truncated .*{what} but the file holds 83 data rows"):
        read_motion(cut)


def test_inputs_that_crashed_ezc3d_are_refused_first(tmp_path, motion) -> None:
    """Found by bench/bench_fuzz.py: ezc3d 1.7 ends the process (SIGSEGV) on each of these."""
    good = write_motion(tmp_path / "good.c3d", motion).read_bytes()
    layout = check_c3d(tmp_path / "good.c3d")
    start = 512 * (good[0] - 1) + 4
    entries, pos = {}, start  # walk the parameter section to find the entries to damage
    while good[pos]:
        n = abs(struct.unpack("b", good[pos:pos + 1])[0])
        name = good[pos + 2: pos + 2 + n].decode()
        off = int.from_bytes(good[pos + 2 + n: pos + 4 + n], "little")
        entries.setdefault(name, pos)
        pos = pos + 2 + n + off
    assert layout.frames == 133 and "UNITS" in entries and "RATE" in entries
    cases = {
        # a parameter turned into a group: its type byte (-1) becomes a negative description length
        "group with a negative description": (entries["UNITS"] + 1, 0xD6),
        # POINT:RATE, a scalar ezc3d reads as value[0], given 4 dimensions (the float's bytes)
        "empty scalar": (entries["RATE"] + 2 + 4 + 2 + 1, 4),
    }
    for what, (at, value) in cases.items():
        bad = bytearray(good)
        bad[at] = value
        path = tmp_path / "bad.c3d"
        path.write_bytes(bytes(bad))
        with pytest.raises(InputError, match="bad.c3d: "):
            read_motion(path)
