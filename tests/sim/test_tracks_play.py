"""`nsa sim play` of a tracks CSV: ARKit weights drive the simulated head through
config/arkit_map.toml (or a fitted tracks retarget), within limits and speed caps."""

from __future__ import annotations

import json

import numpy as np

from nsa.cli import main
from nsa.io.mocap import Tracks, write_tracks


def _blink_and_open(path, fps=60.0, blink_s=0.08):
    t = np.arange(90) / fps
    jaw = 0.5 - 0.5 * np.cos(2 * np.pi * t / 1.5)        # opens and closes over 1.5 s
    blink = np.exp(-((t - 0.75) / blink_s) ** 2)          # one blink
    return write_tracks(path, Tracks(("jawOpen", "eyeBlinkLeft", "eyeBlinkRight", "mouthSmileLeft"),
                                     np.column_stack([jaw, blink, blink, 0.3 * jaw]), fps))


def test_tracks_drive_the_sim_within_limits(tmp_path, capsys) -> None:
    csv = _blink_and_open(tmp_path / "t.csv")
    assert main(["-q", "sim", "play", str(csv), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["tracks"]["driver"] == "map" and out["frames"] == 90
    assert not out["limit_violations"] and not out["speed_violations"]
    assert out["gate"]["clips_by_kind"]["limit"] == 0


def test_a_fast_blink_is_planned_within_the_caps_not_clipped(tmp_path, capsys) -> None:
    csv = _blink_and_open(tmp_path / "t.csv", blink_s=0.06)  # faster than the lids' speed cap
    assert main(["-q", "sim", "play", str(csv), "--json", "--no-plan"]) == 0
    raw = json.loads(capsys.readouterr().out)
    raw_clips = raw["gate"]["clips_by_kind"]
    assert raw["planned"] is False and raw_clips["velocity"] + raw_clips["acceleration"] > 0
    assert main(["-q", "sim", "play", str(csv), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    print(f"gate clips raw {raw_clips}, planned {out['gate']['clips_by_kind']}; tracking rms "
          f"raw {raw['tracking_mm']['rms']:.2f} mm, planned {out['tracking_mm']['rms']:.2f} mm")
    assert out["planned"] is True and sum(out["gate"]["clips_by_kind"].values()) == 0
    assert not out["limit_violations"] and not out["speed_violations"]


def test_mismatched_kinds_are_one_line_errors(tmp_path, capsys) -> None:
    csv = _blink_and_open(tmp_path / "t.csv")
    bad = tmp_path / "map.toml"
    bad.write_text('name = "x"\n[servo.jaw]\njawOpen = 0.3\n')  # eyeBlink*, mouthSmileLeft unmapped
    assert main(["sim", "play", str(csv), "--tracks-map", str(bad)]) == 1
    err = capsys.readouterr().err.strip()
    assert "eyeBlinkLeft" in err and str(bad) in err and "\n" not in err
