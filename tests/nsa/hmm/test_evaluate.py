"""The evaluation protocol end to end on a small corpus (through the CLI), its metrics, and
synthesis from real recorded non-speech audio."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from nsa.research.evaluate import METHODS, cell_stats, evaluate_real_audio, rms_mm, velocity_error


@pytest.fixture(scope="session")
def quick_results(small_corpus, tmp_path_factory):
    from nsa.cli import main

    out = tmp_path_factory.mktemp("eval")
    code = main(["eval", str(small_corpus), "--protocol", "quick", "--json", str(out / "e.json"),
                 "--md", str(out / "e.md"), "--jobs", "1"])
    assert code == 0
    return json.loads((out / "e.json").read_text()), (out / "e.md").read_text()


def test_results_carry_the_keys_others_rely_on(quick_results):
    res, _ = quick_results
    for m in METHODS:
        for key in ("T1_mean_rms_mm", "T2_mean_rms_mm", "T3_best_mean_rms_mm", "T3_worst_mean_rms_mm"):
            assert math.isfinite(res["summary"][m][key]), (m, key)
    # The headline fractions are recomputed from the per-take rows they summarise.
    by_method = res["t3_best_beats_worst_fraction_by_method"]
    assert by_method["avhmm"] == res["t3_best_beats_worst_fraction"]
    # A choice was scored when some held-out take's best-LL model is not its worst-LL one (the quick
    # protocol's two performers leave one candidate per action: then the fractions are null).
    chose = any(s["best"] != s["worst"] for s in res["t3_selection"])
    for m in ("avhmm", "avhmm+", "state_means"):
        cells: dict = {}
        for r in res["takes"]:
            if r["table"] == "T3" and r["method"] == m:
                cells.setdefault((r["person"], r["action"]), {"best": [], "worst": []})[r["pick"]].append(r["rms_mm"])
        wins = [np.mean(c["best"]) < np.mean(c["worst"]) for c in cells.values()]
        assert cells and by_method[m] == (pytest.approx(np.mean(wins)) if chose else None), m
    print(f"[eval quick] action accuracy {res['action_accuracy']:.3f}, unknown voice "
          f"{res['action_accuracy_unknown_voice']:.3f}")
    assert res["action_accuracy"] >= 0.75, "the bank should tell synthetic actions apart"
    assert [r["K"] for r in res["k_sweep"]] == [3, 5]
    n_test = len({r["take_id"] for r in res["takes"] if r["table"] == "T1"})
    assert sum(r["table"] == "T1" for r in res["takes"]) == n_test * len(METHODS)


def test_methods_that_listen_beat_the_mean_face(quick_results):
    s = quick_results[0]["summary"]
    for m in ("avhmm", "avhmm+", "knn", "ridge"):
        assert s[m]["T1_mean_rms_mm"] < s["mean_face"]["T1_mean_rms_mm"], m


def test_markdown_has_the_papers_tables(quick_results):
    md = quick_results[1]
    for heading in ("## Summary", "## T1", "## T2", "## T3", "Sex analysis", "## K sweep"):
        assert heading in md
    t1 = md.split("## T1")[1].split("##")[0]
    assert "| P01 |" in t1 and "| P02 |" in t1 and "laugh" in t1 and "sneeze" in t1


def test_rms_is_the_root_mean_squared_marker_distance(rng):
    X = rng.normal(size=(5, 30, 3))
    shift = np.zeros(3)
    shift[0] = 2.0
    assert rms_mm(X + shift, X) == pytest.approx(2.0, rel=1e-12)
    with pytest.raises(ValueError, match="markers"):
        rms_mm(X[:4], X)
    assert cell_stats([1.0, 3.0]) == {"mean": 2.0, "min": 1.0, "max": 3.0, "n": 2}


def test_velocity_error_sees_jitter_that_rms_hides(rng):
    t = np.linspace(0, 2 * np.pi, 120)
    X = np.zeros((120, 30, 3))
    X[..., 1] = 5 * np.sin(t)[:, None]
    jitter = X + 0.3 * rng.choice([-1.0, 1.0], size=X.shape)
    lagged = np.roll(X, 3, axis=0)
    # Comparable position error, far larger velocity error for the jittery one.
    assert velocity_error(jitter, X, 60) > 5 * velocity_error(lagged, X, 60)


def test_real_nonverbal_audio_gives_finite_in_range_motion(shared_data, small_bank):
    res = evaluate_real_audio(small_bank, shared_data / "nonverbal", limit=12)
    print({k: v for k, v in res.items() if k != "rows"})
    assert res["clips"] == 12 and res["all_finite"] and res["all_in_range"]


def _one_take_per_cell(corpus, out) -> None:
    """A manifest in ``out`` of take 1 of P01 and P02 in ``corpus``: one take per performer x
    action, so T1/T2 have nothing to hold out."""
    import csv

    rows = list(csv.DictReader((corpus / "manifest.csv").open()))
    keep = [r for r in rows if r["take"] == "1" and r["performer"] in ("P01", "P02")]
    with (out / "manifest.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        for r in keep:
            w.writerow({**r, "audio": str(corpus / r["audio"]), "motion": str(corpus / r["motion"])})


def test_one_take_per_cell_prints_dashes_and_why(small_corpus, tmp_path, capsys):
    """A researcher's set with one take per performer x action: T1/T2 have nothing to hold out.
    The console says so and prints "–" as the Markdown does, not "nan" and "action accuracy nan%"."""
    from nsa.cli import main

    _one_take_per_cell(small_corpus, tmp_path)
    capsys.readouterr()
    assert main(["eval", str(tmp_path), "--protocol", "quick", "--jobs", "1",
                 "--json", str(tmp_path / "e.json")]) == 0
    out = capsys.readouterr().out
    assert "nan" not in out, out
    assert "no T1/T2 scores" in out and "–" in out.splitlines()[1]
    # two performers, one take each: T3's held-out performer meets one model per action, best = worst
    assert "T3 best beats worst: – (each cell had one model to choose from)" in out, out
    # ... so the JSON's fraction is null (no choice was scored), not 0.0; the cells are still listed
    res = json.loads((tmp_path / "e.json").read_text())
    assert res["t3_cells"] and all(c["best_rms_mm"] == c["worst_rms_mm"] for c in res["t3_cells"])
    assert res["t3_best_beats_worst_fraction"] is None
    assert all(v is None for v in res["t3_best_beats_worst_fraction_by_method"].values())


def test_one_take_per_cell_sweeps_k_without_numpys_empty_mean(small_corpus, tmp_path):
    """The K sweep scores T1's held-out takes; with one take per cell there are none, and each K
    printed numpy's "Mean of empty slice" and "invalid value" RuntimeWarnings (8 lines for the
    EMA pair of docs/CORPUS.md under `nsa eval`, C's first hour). Its mean is null, quietly."""
    import warnings

    from nsa.dataset import Dataset
    from nsa.research.evaluate import evaluate

    _one_take_per_cell(small_corpus, tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        res = evaluate(Dataset.load(tmp_path), "quick", n_jobs=1)
    assert [k["K"] for k in res["k_sweep"]] == [3, 5] and all(k["mean_rms_mm"] is None for k in res["k_sweep"])
