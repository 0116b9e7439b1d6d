"""``nsa live --events FILE|-``: the session's events as JSON lines while it runs, for a program
that reacts to them (docs/results/integrator_walkthrough.md: before, ``nsa live`` wrote nothing
on stdout until it ended).

- Lines arrive while the session runs (the first event's onset is read before nsa exits), each
  one JSON object with the keys docs/JSON.md names, in order (onset, choices, offset per event;
  end last), and the offsets' events are the ``--json`` document's events.
- A reader that stops reading never delays the frame loop: the observer returns at once, lines
  it cannot take are counted, and the end does not wait for it.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from nsa.io.audio import save_audio
from nsa.live.event_lines import EventLines
from nsa.live.records import EventRecord
from tests.nsa.live.test_json_docs import _check, _section

SR = 48000


def _two_sounds(corpus_clips, tmp_path):
    x = corpus_clips["laugh"][: int(1.0 * SR)]
    gap = np.zeros(int(0.8 * SR), np.float32)
    sig = np.concatenate([gap, x, gap, x, gap])
    sig = sig + np.random.default_rng(7).normal(0, 1e-3, len(sig)).astype(np.float32)
    return save_audio(tmp_path / "two laughs.wav", sig, SR)


def test_the_events_arrive_as_lines_while_the_session_runs(tiny_bank_dir, corpus_clips, tmp_path):
    clip = _two_sounds(corpus_clips, tmp_path)
    stats = tmp_path / "stats.json"
    proc = subprocess.Popen([sys.executable, "-m", "nsa.cli", "live", "--input-file", str(clip), "--realtime",
                             "--backend", "mock", "--model", str(tiny_bank_dir), "--events", "-",
                             "--stats", str(stats)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        first = proc.stdout.readline()
        running_at_first_line = proc.poll() is None
        rest, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err[-2000:]
    assert running_at_first_line, "the first line came only when nsa ended"
    lines = [json.loads(line) for line in [first, *rest.splitlines()]]   # every line one JSON object
    keys = _section("Live event lines")
    for line in lines:
        _check(line, keys, f"--events line {line['type']}", always=False)
        assert {"type", "t_s"} <= set(line)
    assert lines[0]["type"] == "onset" and lines[-1] == {"type": "end", "t_s": lines[-1]["t_s"],
                                                          "stop_reason": "end of input"}
    events = json.loads(stats.read_text())["events"]
    assert len(events) == 2
    # per event: onset, its choices in order, offset with the document's event
    k = 0
    for ev in events:
        assert lines[k] == {"type": "onset", "t_s": lines[k]["t_s"], "onset_s": ev["onset_s"]}
        chosen = [ln["choice"] for ln in lines[k + 1:k + 1 + len(ev["choices"])]]
        assert chosen == ev["choices"] and all(ln["type"] == "choice" for ln in lines[k + 1:k + 1 + len(chosen)])
        k += 1 + len(chosen)
        assert lines[k]["type"] == "offset" and lines[k]["event"] == ev
        k += 1
    assert k == len(lines) - 1
    t = [ln["t_s"] for ln in lines]
    assert t == sorted(t) and t[0] >= events[0]["onset_s"]
    assert "frames" in err and "events" in err   # the summary for a person, on stderr


def test_events_to_stdout_and_json_to_stdout_is_a_usage_error(tiny_bank_dir, tmp_path):
    r = subprocess.run([sys.executable, "-m", "nsa.cli", "live", "--input-file", str(tmp_path / "x.wav"),
                        "--backend", "mock", "--model", str(tiny_bank_dir), "--events", "-", "--json"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--events" in r.stderr and "stdout" in r.stderr


class _Stuck:
    """A reader that stopped reading: every write blocks until released."""

    def __init__(self):
        self.release = threading.Event()
        self.lines: list[str] = []

    def write(self, s: str) -> int:
        self.release.wait()
        self.lines.append(s)
        return len(s)

    def flush(self) -> None:
        pass


class _Pipe:
    def __init__(self):
        self.events: list[EventRecord] = []


def test_a_reader_that_stops_reading_never_delays_the_frame_loop(monkeypatch) -> None:
    import nsa.live.event_lines

    monkeypatch.setattr(nsa.live.event_lines, "CLOSE_WAIT_S", 0.2)   # the end's wait, short here
    out, pipe = _Stuck(), _Pipe()
    lines = EventLines(out, 60.0, queue_lines=8)   # type: ignore[arg-type]
    lines.attach(pipe)
    rec = EventRecord(onset_frame=30)
    worst = 0.0
    for k in range(600):   # 10 s of frames: one event, a choice every 15 frames
        if k % 15 == 0:
            rec.choices.append({"at_s": k / 60, "applied_at_s": k / 60, "action": "laugh", "model": "m",
                                "confidence": 0.9, "probs": {"laugh": 0.9}, "ood_fraction": 0.0})
        t0 = time.perf_counter()
        lines(k / 60, None, None, None, rec.to_dict(60.0))
        worst = max(worst, time.perf_counter() - t0)
    rec.offset_frame = 600
    pipe.events.append(rec)
    t0 = time.perf_counter()
    lines.close("end of input")
    took = time.perf_counter() - t0
    assert worst < 0.05, f"an observer call took {worst * 1e3:.1f} ms with the reader stuck"
    assert lines.dropped > 0 and took < 1.0, took   # the end does not wait for the stuck reader
    out.release.set()
    time.sleep(0.1)
    got = [json.loads(s) for s in out.lines]
    assert got and got[0]["type"] == "onset"   # what was written is whole lines, in order
    assert lines.written + lines.dropped == 1 + 40 + 1 + 1   # onset, 40 choices, offset, end


@pytest.mark.parametrize("between", [True, False])
def test_an_event_that_begins_and_ends_between_two_frames_is_reported_whole(between) -> None:
    class Collect:
        def __init__(self):
            self.lines: list[str] = []

        def write(self, s: str) -> int:
            self.lines.append(s)
            return len(s)

        def flush(self) -> None:
            pass

    out, pipe = Collect(), _Pipe()
    lines = EventLines(out, 60.0)   # type: ignore[arg-type]
    lines.attach(pipe)
    rec = EventRecord(onset_frame=6, offset_frame=9, choices=[{"at_s": 0.12, "action": "sneeze"}])
    if not between:
        lines(0.1, None, None, None, rec.to_dict(60.0))   # seen once while it sounded
    pipe.events.append(rec)
    lines(0.2, None, None, None, None)
    lines.close("end of input")
    got = [json.loads(s) for s in out.lines]
    assert [g["type"] for g in got] == ["onset", "choice", "offset", "end"]
    assert got[2]["event"]["offset_s"] == pytest.approx(9 / 60)
