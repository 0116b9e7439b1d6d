"""--view: a session streamed to rerun is recorded to an .rrd file (no display needed) that reads
back with every stream (audio level, events, servo targets / sent / measured, the rendered rig)
on one monotonic session timeline."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

rr = pytest.importorskip("rerun", reason="rerun-sdk is not installed (pip install 'nsa[view]')")


def _read_rrd(path: Path) -> dict[str, list[int]]:
    import pyarrow as pa
    from rerun.chunk import RrdReader

    times: dict[str, list[int]] = {}
    for chunk in RrdReader(path).stream():
        rb = chunk.to_record_batch()
        if "session_time" in rb.schema.names:
            times.setdefault(chunk.entity_path, []).extend(rb.column("session_time").cast(pa.int64()).to_pylist())
    return times


def test_replayed_session_is_recorded_and_reads_back(face_rig, renderer_factory, smooth_poses, tmp_path: Path) -> None:
    from nsa.app.view import SessionView, ViewedGate, measure_from
    from nsa.live.drive import play_frames
    from sim.backend import SimBackend
    from sim.playback import gate_on_sim_time
    from sim.render import PoseRenderer

    renderer_factory(width=64, height=48).close()  # skips when no GL backend works
    q = smooth_poses(90)
    path = tmp_path / "session.rrd"
    backend = SimBackend()
    gate = gate_on_sim_time(backend)
    with SessionView(path, face_rig.servo_names, renderer=lambda: PoseRenderer(face_rig, 160, 128),
                     render_hz=10.0) as view:
        view.audio_levels(np.arange(90) / 60.0, np.linspace(-5, 2, 90))
        events = iter([None] * 30 + [{"onset_s": 0.5, "action": None}] * 10
                      + [{"onset_s": 0.5, "action": "laugh", "confidence": 0.9, "model": "P01_laugh"}] * 40
                      + [None] * 10)
        def paced_event():
            # at the live rate: unpaced, the 90 frames can be over before the render thread has
            # its GL context, and every pose after the first queued one is (rightly) skipped
            time.sleep(1 / 60)
            return next(events)

        shown = ViewedGate(gate, view, 60.0, measure_from(backend, face_rig.servo_names), event=paced_event)
        played = play_frames(shown, q)
    assert played.frames == 90 and played.stop_reason is None
    times = _read_rrd(path)
    print({k: len(v) for k, v in times.items()})
    for entity in ("/servos/target", "/servos/sent", "/servos/measured", "/audio/level_db"):
        assert len(times[entity]) == 90, entity
    # a line at the onset, when the action and model are chosen, and at the end
    assert [t / 1e9 for t in times["/events"]] == pytest.approx([30 / 60, 40 / 60, 80 / 60])
    assert len(times["/rig"]) >= 3  # rendered off the loop at up to 10 Hz (a slow frame is skipped)
    for entity, t in times.items():
        assert np.all(np.diff(t) >= 0), f"{entity}: timestamps go back"
    assert times["/servos/sent"][-1] == pytest.approx(89 / 60 * 1e9, abs=1e3)


def test_view_refuses_a_target_that_is_not_a_recording(tmp_path: Path) -> None:
    from nsa.app.view import SessionView, ViewError

    with pytest.raises(ViewError, match=r"expected a file name ending in \.rrd"):
        SessionView(tmp_path / "session.mp4", ("jaw",))
