"""The synthetic corpus: deterministic, structured like the real actions, audio and face coupled,
face ahead of the voice, built atomically and cached."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nsa.corpus import GENERATOR_VERSION, default_corpus, generate_take, make_corpus
from nsa.corpus.make import TakeSpec
from nsa.corpus.performer import sample_performer
from nsa.errors import InputError
from nsa.features import mfcc
from nsa.io.mocap import read_motion
from nsa.markers import MARKER_INDEX


def test_generation_is_deterministic_and_seeded() -> None:
    spec = TakeSpec(1, "sneeze", 3, 11, 60, 48000, 0.3, 1.5, "world")
    a1, x1, _ = generate_take(spec)
    a2, x2, _ = generate_take(spec)
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_array_equal(x1, x2)
    a3, _, _ = generate_take(TakeSpec(1, "sneeze", 3, 12, 60, 48000, 0.3, 1.5, "world"))
    assert a3.shape != a1.shape or not np.array_equal(a3, a1)


def test_default_performers_are_four_female_four_male_within_ranges() -> None:
    perfs = [sample_performer(i, 0) for i in range(8)]
    assert [p.sex for p in perfs].count("F") == 4 and [p.sex for p in perfs].count("M") == 4
    for p in perfs:
        lo, hi = (185, 245) if p.sex == "F" else (95, 140)
        assert lo <= p.f0 <= hi
        assert 13.8 <= p.vtl_cm <= 18.0 and 0.03 <= p.lag_s <= 0.08
    # performers differ in more than one constant: face proportions and expressivity vary too
    assert np.std([p.dims[0] for p in perfs]) > 0.01
    assert np.std([p.au_gain[0] for p in perfs]) > 0.05


def test_corpus_files_and_metadata(small_corpus, small_dataset) -> None:
    meta = json.loads((small_corpus / "corpus.json").read_text())
    assert meta["params"]["seed"] == 7 and len(meta["performers"]) == 4
    assert len(meta["takes"]) == len(small_dataset)
    raw = [read_motion(r.motion) for r in small_dataset.takes]
    assert all(m.fps == 60 and len(m.names) == 30 for m in raw)
    n_missing = sum(int(np.isnan(m.points).any(axis=2).sum()) for m in raw)
    assert n_missing > 0, "the corpus should carry capture dropouts for the importer to fill"
    assert not list(small_corpus.parent.glob(".corpus.building-*"))


def test_action_structure(small_corpus, small_takes) -> None:
    meta = {t["take_id"]: t for t in json.loads((small_corpus / "corpus.json").read_text())["takes"]}
    for tk in small_takes:
        ev = meta[tk.take_id]["events"]
        kinds = [e[0] for e in ev]
        dur = tk.n_frames / tk.fps
        if tk.action == "laugh":
            bursts = [e for e in ev if e[0] == "burst"]
            assert 3 <= len(bursts) <= 8 and kinds[-1] == "inhale"
            rate = (len(bursts) - 1) / (bursts[-1][1] - bursts[0][1])
            assert 3.2 <= rate <= 6.0
        elif tk.action == "cry":
            assert "sob" in kinds and "gasp" in kinds
        elif tk.action == "sneeze":
            assert kinds.index("build") < kinds.index("burst")
        elif tk.action == "yawn":
            opening = next(e for e in ev if e[0] == "open")
            assert 1.5 <= opening[2] - opening[1] <= 4.0 and kinds.index("open") < kinds.index("exhale")
        assert 1.0 < dur < 10.0


def test_events_are_audible(small_corpus, small_takes) -> None:
    """Where the script vocalises the audio is far louder than the silence around the action."""
    meta = {t["take_id"]: t for t in json.loads((small_corpus / "corpus.json").read_text())["takes"]}
    for tk in small_takes:
        events = meta[tk.take_id]["events"]
        e = mfcc(tk.audio, tk.sr, tk.fps, preemph=0.0, energy="absolute")[:, 0]  # band log energy
        t = np.arange(len(e)) / tk.fps
        voiced = np.zeros(len(e), bool)
        for kind, a, b in events:
            if kind in ("burst", "sob", "exhale"):
                voiced |= (t >= a) & (t <= b)
        start, end = min(a for _, a, _ in events), max(b for _, _, b in events)
        silent = (t < start - 0.1) | (t > end + 0.6)
        assert silent.sum() >= 3
        margin_db = 10 / np.log(10) * (e[voiced].mean() - e[silent].mean())
        print(f"{tk.take_id}: vocalisation {margin_db:.0f} dB above the surrounding silence")
        assert margin_db > 25, tk.take_id


def _jaw(prep, tk):
    X = prep.normalise_markers(tk.markers, tk.performer)
    return np.linalg.norm(X[:, MARKER_INDEX["CHIN"]] - X[:, MARKER_INDEX["NB"]], axis=1)


def test_face_leads_voice(small_prep, small_takes) -> None:
    """Cross-correlating jaw opening with audio energy over laughs peaks with the audio later."""
    lags = np.arange(-10, 11)
    cc = np.zeros(len(lags))
    for tk in small_takes:
        if tk.action != "laugh":
            continue
        j = _jaw(small_prep, tk)
        e = mfcc(tk.audio, tk.sr, tk.fps)[:, 0]
        j, e = (j - j.mean()) / j.std(), (e - e.mean()) / e.std()
        T = len(j)
        for k, lag in enumerate(lags):
            cc[k] += np.mean(j[max(0, -lag):T - max(0, lag)] * e[max(0, lag):T - max(0, -lag)])
    best = int(lags[np.argmax(cc)])
    print(f"jaw -> audio energy cross-correlation peaks at {best} frames ({1000 * best / 60:.0f} ms)")
    assert 1 <= best <= 8


def _first_canonical_correlation(V: np.ndarray, A: np.ndarray) -> float:
    def whiten(X):
        X = X - X.mean(axis=0)
        u, s, _ = np.linalg.svd(X, full_matrices=False)
        return u[:, s > 1e-8 * s[0]]
    return float(np.linalg.svd(whiten(V).T @ whiten(A), compute_uv=False)[0])


def test_audio_and_face_are_two_views_of_one_state(small_prep, small_takes) -> None:
    V = np.concatenate([small_prep.transform(t.markers, t.performer) for t in small_takes])
    # Raw features: per-take CMVN rescales each take's audio, which a pooled linear CCA reads
    # as a change of relationship (the generator's coupling is what this test is about).
    A_list = [mfcc(t.audio, t.sr, t.fps, raw=True) for t in small_takes]
    A = np.concatenate(A_list)
    paired = _first_canonical_correlation(V, A)
    # the same frames with the audio of a different take (rolled by one take): no shared state
    rolled = np.concatenate(A_list[1:] + A_list[:1])
    n = min(len(rolled), len(V))
    shuffled = _first_canonical_correlation(V[:n], rolled[:n])
    print(f"first canonical correlation: paired {paired:.3f}, mismatched takes {shuffled:.3f}")
    assert paired > 0.8 and paired > shuffled + 0.2


def test_interrupted_build_leaves_nothing(tmp_path) -> None:
    out = tmp_path / "c"
    with pytest.raises(ValueError):
        make_corpus(out, performers=1, takes=1, dropouts=-1.0, workers=1)  # fails mid-build
    assert not out.exists() and list(tmp_path.iterdir()) == []
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "x.txt").write_text("mine")
    with pytest.raises(InputError, match="not a corpus"):
        make_corpus(tmp_path / "notes", performers=1, takes=1)
    with pytest.raises(InputError, match="unknown action"):
        make_corpus(out, actions=("giggle",))


def test_default_corpus_is_built_once(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("NSA_CACHE", str(tmp_path))
    dead = tmp_path / f".corpus-v{GENERATOR_VERSION}-p1-t1-s0.building-999999999-1"  # a killed build
    dead.mkdir()
    alive = tmp_path / f".corpus-v{GENERATOR_VERSION}-p1-t1-s0.building-{os.getpid()}-1"  # still running
    alive.mkdir()
    p1 = default_corpus(performers=1, takes=1)
    stamp = os.stat(p1 / "manifest.csv").st_mtime_ns
    p2 = default_corpus(performers=1, takes=1)
    assert p1 == p2 and os.stat(p2 / "manifest.csv").st_mtime_ns == stamp
    assert p1.parent == tmp_path and (p1 / "corpus.json").is_file()
    assert not dead.exists() and alive.exists()
    # finding the cached corpus loads neither the generator nor scipy.signal (every `nsa replay`
    # and `nsa live` start with the default bank does it)
    import subprocess
    import sys

    code = ("import sys; from nsa.corpus import default_corpus; print(default_corpus(performers=1, takes=1)); "
            "print(sorted(m for m in sys.modules if m.startswith(('scipy.signal', 'nsa.corpus.make'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "NSA_CACHE": str(tmp_path)})
    lines = out.stdout.strip().splitlines()
    assert lines == [str(p1), "[]"], out.stdout + out.stderr


@settings(derandomize=True, max_examples=12, deadline=None)
@given(perf=st.integers(0, 15), action=st.sampled_from(["laugh", "cry", "sneeze", "yawn"]),
       take=st.integers(1, 50), seed=st.integers(0, 10_000))
def test_any_take_is_well_formed(perf: int, action: str, take: int, seed: int) -> None:
    audio, x, info = generate_take(TakeSpec(perf, action, take, seed, 60, 48000, 0.3, 1.5, "none"))
    T = info["frames"]
    assert x.shape == (T, 30, 3) and audio.shape == (T * 800,)
    assert np.isfinite(audio).all() and np.abs(audio).max() <= 0.95 + 1e-6
    assert np.abs(audio).max() > 0.01  # audible
    missing = np.isnan(x).any(axis=2)
    assert missing.mean() < 0.02 and np.isfinite(x[~missing]).all()
    run = max((np.diff(np.flatnonzero(np.diff(np.r_[0, m, 0]))))[::2].max(initial=0) for m in missing.T)
    assert run <= 8  # dropouts stay short enough for the importer to fill


def test_parallel_build_writes_the_same_corpus(tmp_path) -> None:
    from nsa.dataset import Dataset

    a = make_corpus(tmp_path / "serial", performers=1, takes=1, seed=5, workers=1)
    b = make_corpus(tmp_path / "parallel", performers=1, takes=1, seed=5, workers=2)
    ra, rb = Dataset.load(a).takes, Dataset.load(b).takes
    assert [r.take_id for r in ra] == [r.take_id for r in rb]
    for x, y in zip(ra, rb):
        assert x.audio.read_bytes() == y.audio.read_bytes()
        np.testing.assert_array_equal(read_motion(x.motion).points, read_motion(y.motion).points)
