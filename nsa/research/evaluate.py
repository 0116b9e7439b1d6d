"""The paper's three experiments (T1, T2, T3), a K sweep, and the baselines on the same splits.

- **T1** person- and action-specific models (K = 10), the first half of each person's takes of an
  action trained, the second half held out.
- **T2** one model per action over all performers (K = 20), the same split.
- **T3** unknown voices: each performer left out in turn; the preprocessor and the person × action
  models are trained on the others; each held-out take is scored under the other performers'
  models for its action and synthesised with the best- and the worst-likelihood model; the sex
  analysis counts how often those are same-sex.
- **K sweep** T1 with the paper's method for several K, in parallel (joblib).

Errors are RMS in mm per take (root of the mean squared per-marker 3-D distance, on the aligned,
identity-normalised markers), then min/max/mean per cell; the temporal metric is the RMS error of
frame-to-frame velocity (mm/s) against a lightly smoothed ground truth (Gaussian, σ = 1 frame).

A tracks data set (``nsa.prep.tracks``: C named channels, ``(T, C, 1)``) is measured the same
way, so ``rms_mm`` is then the RMS over frames and channels in the channels' own units (the keys
keep their names); ``kind`` says which, and tracks results add ``channels`` and ``per_channel``
(each method's mean per-channel RMS per table).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from nsa.research.baselines import KnnRegressor, MeanFace, RidgeRegressor
from nsa.errors import InputError
from nsa.config import SYNTH_METHODS, load_model_config
from nsa.hmm.bank import Bank
from nsa.hmm.synth import (PAPER, SynthOptions, Synthesizer, combine_frames, far_fraction,
                            options_for)
from nsa.hmm.takes import PreparedTake, features_config, prepare_takes, unseen_offsets
from nsa.hmm.train import default_bank, fit_models, fit_preprocessor, hmm_params
from nsa.parallel import run_tasks
from nsa.prep.tracks import preprocessor_kind

log = logging.getLogger(__name__)

METHODS = ("avhmm", "avhmm+", "state_means", "mean_face", "knn", "ridge")
SELECTING = ("avhmm", "avhmm+", "state_means")  # methods that pick a model from the bank in T3


@dataclass(frozen=True)
class Protocol:
    name: str
    k_t1: int = 10
    k_t2: int = 20
    k_t3: int = 10
    sweep: tuple[int, ...] = (5, 10, 15, 20)
    t3_folds: int | None = None  # held-out performers (None: all)
    n_restarts: int = 3
    n_iter: int = 30


PROTOCOLS = {
    "paper": Protocol("paper"),
    "quick": Protocol("quick", k_t1=4, k_t2=6, k_t3=4, sweep=(3, 5), t3_folds=2, n_restarts=1,
                      n_iter=10),
}


# -- metrics -------------------------------------------------------------------------------------
def rms_mm(X_hat: np.ndarray, X: np.ndarray) -> float:
    """Root of the mean (over frames and markers) squared 3-D marker distance, in mm."""
    if X_hat.shape != X.shape:
        raise InputError(f"synthesised {X_hat.shape} vs captured {X.shape}", field="markers")
    return float(np.sqrt(((X_hat - X) ** 2).sum(-1).mean()))


def velocity_error(X_hat: np.ndarray, X: np.ndarray, fps: float, sigma: float = 1.0) -> float:
    """RMS error (mm/s) of per-marker velocity against the ground truth smoothed by σ frames."""
    from scipy.ndimage import gaussian_filter1d

    if len(X) < 2:
        return 0.0
    ref = gaussian_filter1d(X, sigma, axis=0, mode="nearest")
    dv = (np.diff(X_hat, axis=0) - np.diff(ref, axis=0)) * fps
    return float(np.sqrt((dv ** 2).sum(-1).mean()))


def cell_stats(values: Sequence[float]) -> dict[str, float]:
    v = np.asarray(values, dtype=float)
    return {"mean": float(v.mean()), "min": float(v.min()), "max": float(v.max()), "n": int(v.size)}


# -- splits --------------------------------------------------------------------------------------
def half_split(takes: Sequence[Any], numbers: dict[str, int]) -> tuple[list[Any], list[Any]]:
    """First half (rounded down, at least one) of each (person, action)'s takes trained, rest
    held out; ``takes`` are anything with ``take_id``, ``performer`` and ``action``."""
    groups: dict[tuple[str, str], list[Any]] = {}
    for t in takes:
        groups.setdefault((t.performer, t.action), []).append(t)
    train, test = [], []
    for key, g in sorted(groups.items()):
        g = sorted(g, key=lambda t: (numbers.get(t.take_id, 0), t.take_id))
        if len(g) < 2:
            log.warning("%s %s has %d take: nothing to hold out", *key, len(g))
            train += g
            continue
        n = max(1, len(g) // 2)
        train += g[:n]
        test += g[n:]
    return train, test


# -- methods -------------------------------------------------------------------------------------
class _Methods:
    """Synthesisers cached per model, and baselines fitted per training group."""

    def __init__(self, prep: Any, options: dict[str, SynthOptions], fps: float):
        self.prep, self.options, self.fps = prep, options, fps
        self._syn: dict[tuple[int, str], Synthesizer] = {}

    def synth(self, model, which: str) -> Synthesizer:
        key = (id(model), which)
        if key not in self._syn:
            self._syn[key] = Synthesizer(model, self.prep, self.options[which])
        return self._syn[key]

    def hmm_params(self, model, take: PreparedTake, plus: bool = True) -> dict[str, np.ndarray]:
        """Each HMM method's output for the take: PCA parameters (T, d), or for avhmm+ the markers
        (T, 30, 3) it renders (with ``[synth.plus]`` detail and GV; head-frame face, no head pose).
        ``plus=False``: no avhmm+ (a caller that renders it otherwise)."""
        out = {"avhmm": self.synth(model, "avhmm").synthesize_params(take.A),
               "avhmm+": self.plus_markers(model, take) if plus else None,
               "state_means": self.synth(model, "avhmm").state_means(take.A)}
        return {m: v for m, v in out.items() if v is not None}

    def plus_markers(self, model, take: PreparedTake) -> np.ndarray:
        return self.synth(model, "avhmm+").synthesize_frames(take.A).markers

    @staticmethod
    def baselines(train: Sequence[PreparedTake]) -> dict[str, Any]:
        V, A = [t.V for t in train], [t.A for t in train]
        return {"mean_face": MeanFace().fit(V, A), "knn": KnnRegressor().fit(V, A),
                "ridge": RidgeRegressor().fit(V, A)}

    def row(self, out: np.ndarray, take: PreparedTake) -> dict[str, Any]:
        """Metrics of one output: PCA parameters (T, d), markers (T, 30, 3) or tracks (T, C, 1);
        for tracks also the RMS of each channel (``rms_per_channel``, track units)."""
        X_hat = out if out.ndim == 3 else self.prep.inverse(out)
        metrics: dict[str, Any] = {"rms_mm": rms_mm(X_hat, take.X),
                                   "vel_err_mm_s": velocity_error(X_hat, take.X, self.fps)}
        if preprocessor_kind(self.prep) == "tracks":
            metrics["rms_per_channel"] = np.sqrt(((X_hat - take.X)[..., 0] ** 2).mean(0)).tolist()
        return metrics


def held_out_fold(raw: Sequence[Any], performer: str, cfg: Any
                  ) -> tuple[Any, list[PreparedTake], list[PreparedTake]]:
    """One T3 fold: the preprocessor fitted on every other performer, their takes (train), and
    the held-out performer's (test, identity-shifted from all of their own frames)."""
    others = [t for t in raw if t.performer != performer]
    mine = [t for t in raw if t.performer == performer]
    prep = fit_preprocessor(others)
    return (prep, prepare_takes(others, prep, cfg),
            prepare_takes(mine, prep, cfg, offsets=unseen_offsets(mine, prep)))


def _row(table: str, take: PreparedTake, method: str, metrics: dict[str, float], **extra) -> dict:
    return {"table": table, "take_id": take.take_id, "person": take.performer, "sex": take.sex,
            "action": take.action, "method": method, **metrics, **extra}


def _group_baselines(train: Sequence[PreparedTake], key: Callable[[PreparedTake], Any]
                     ) -> dict[Any, dict[str, Any]]:
    groups: dict[Any, list[PreparedTake]] = {}
    for t in train:
        groups.setdefault(key(t), []).append(t)
    return {k: _Methods.baselines(g) for k, g in groups.items()}


# -- the protocol ----------------------------------------------------------------------------------
def evaluate(dataset: Any, protocol: str | Protocol = "paper", n_jobs: int = 2, seed: int = 0,
             progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run T1, T2, T3 and the K sweep on a ``nsa.dataset.Dataset``; returns the results dict."""
    proto = PROTOCOLS[protocol] if isinstance(protocol, str) else protocol
    say = progress or (lambda msg: log.info("%s", msg))
    timing: dict[str, float] = {}
    t_start = time.perf_counter()
    options = {m: options_for(m) for m in SYNTH_METHODS}
    cfg = features_config()
    base_params = hmm_params({"random_state": seed, "n_restarts": proto.n_restarts,
                              "n_iter": proto.n_iter})
    top_n = load_model_config()["bank"]["plus_top_n"]

    say(f"loading {len(dataset)} takes")
    raw = dataset.load_takes()
    if len({t.performer for t in raw}) < 2:
        raise InputError("evaluation needs at least two performers (T3 leaves one out)",
                         field="performers")
    numbers = {t.take_id: t.record.take for t in raw}
    fps = raw[0].fps
    rows: list[dict[str, Any]] = []

    # T1 / T2 share one split and one preprocessor fitted on the training halves.
    t0 = time.perf_counter()
    split_ids = {t.take_id for t in half_split(raw, numbers)[0]}
    prep = fit_preprocessor([r for r in raw if r.take_id in split_ids])
    prepared = prepare_takes(raw, prep, cfg)
    train, test = ([t for t in prepared if t.take_id in split_ids],
                   [t for t in prepared if t.take_id not in split_ids])
    timing["prepare_s"] = time.perf_counter() - t0

    # T1, T2, T3's folds and the K sweep are independent once the takes are prepared: one
    # fan-out (nsa.parallel.run_tasks), the longest tasks first, keeps every worker busy to the
    # end; each task fits its own models in its worker.
    performers = sorted({t.performer for t in raw})
    held_out = performers if proto.t3_folds is None else performers[:proto.t3_folds]
    say(f"T1 ({len({(t.performer, t.action) for t in train})} person x action models, "
        f"K={proto.k_t1}), T2 (one model per action, K={proto.k_t2}), T3 ({len(held_out)} folds, "
        f"one performer held out, K={proto.k_t3}) and the K sweep over {proto.sweep}")
    t0 = time.perf_counter()
    # (longest first: T2's K = 20 models on every performer, the folds, the sweep, T1)
    tasks = {"T2": (_t12, ("T2", "action", proto.k_t2, train, test, base_params, prep, cfg, options, fps)),
             **{("T3", p): (_t3_fold, (raw, p, proto, base_params, cfg, options, fps, top_n))
                for p in held_out},
             **{("K", K): (_sweep_one, (K, train, test, prep, base_params, fps))
                for K in sorted(proto.sweep, reverse=True)},
             "T1": (_t12, ("T1", "person-action", proto.k_t1, train, test, base_params, prep, cfg,
                           options, fps))}
    done = dict(zip(tasks, run_tasks(list(tasks.values()), n_jobs,
                                     f"evaluation: {len(tasks)} tasks (T1, T2, T3 folds, K sweep)")))
    timing["tasks_s"] = time.perf_counter() - t0
    rows += done["T1"]["rows"] + done["T2"]["rows"]
    action_accuracy = done["T1"]["action_accuracy"]
    timing.update(done["T1"]["timing"])
    timing.update(done["T2"]["timing"])
    sweep = [done["K", K] for K in proto.sweep]
    t3 = _t3([done["T3", p] for p in held_out], {t.performer: t.record.sex for t in raw}, rows)
    timing.update(t3.pop("timing"))
    # per-task seconds (the tasks ran side by side: tasks_s is their wall time together)
    timing["sweep_s"] = float(sum(r["seconds"] for r in sweep))
    timing["total_s"] = time.perf_counter() - t_start

    results = {"protocol": asdict(proto), "seed": seed,
               "dataset": {"folder": str(getattr(dataset, "folder", "")), "takes": len(raw),
                           "performers": sorted({t.performer for t in raw}),
                           "actions": sorted({t.action for t in raw}),
                           "frames": int(sum(len(t.markers) for t in raw)), "fps": fps},
               "pca_components": int(prep.n_components_),
               "options": {"avhmm": options["avhmm"].to_dict(),
                           "avhmm+": {**options["avhmm+"].to_dict(), "top_n": top_n}},
               "methods": list(METHODS), "takes": rows, "action_accuracy": action_accuracy,
               "k_sweep": sweep, "timing": timing, **t3}
    results["tables"] = tables(rows)
    results["summary"] = summary(rows)
    results["kind"] = preprocessor_kind(prep)
    if results["kind"] == "tracks":
        results["channels"] = list(prep.channels_)
        results["per_channel"] = per_channel(rows, prep.channels_)
    return results


def _t12(table: str, mode: str, K: int, train, test, base_params, prep, cfg, options, fps
         ) -> dict[str, Any]:
    """T1 (``mode`` person-action) or T2 (action): fit the models on the training halves, then
    every method on the held-out takes; T1 also classifies their actions with its bank."""
    t0 = time.perf_counter()
    entries = fit_models(train, mode, {**base_params, "n_states": K}, n_jobs=1)
    train_s = time.perf_counter() - t0
    group = (lambda t: (t.performer, t.action)) if mode == "person-action" else (lambda t: t.action)
    models = {_entry_key(e, mode): e.model for e in entries}
    base = _group_baselines(train, group)
    methods = _Methods(prep, options, fps)
    rows: list[dict[str, Any]] = []
    for take in test:
        for m, V in methods.hmm_params(models[group(take)], take).items():
            rows.append(_row(table, take, m, methods.row(V, take)))
        for m, b in base[group(take)].items():
            rows.append(_row(table, take, m, methods.row(b.predict(take.A), take)))
    out: dict[str, Any] = {"rows": rows}
    if table == "T1":
        bank = Bank(entries, prep, cfg, fps=fps)
        hits = [bank.classify_action(t.A)[0] == t.action for t in test]
        out["action_accuracy"] = float(np.mean(hits)) if hits else float("nan")
    out["timing"] = {f"{table}_train_s": train_s, f"{table}_total_s": time.perf_counter() - t0}
    return out


def _entry_key(entry: Any, mode: str) -> Any:
    return (entry.person, entry.action) if mode == "person-action" else entry.action


def _t3_fold(raw, p: str, proto: Protocol, base_params, cfg, options, fps, top_n) -> dict[str, Any]:
    """One T3 fold: performer ``p`` held out; its rows, selections and action hits."""
    t_fold = time.perf_counter()
    prep, train, test = held_out_fold(raw, p, cfg)
    t0 = time.perf_counter()
    entries = fit_models(train, "person-action", {**base_params, "n_states": proto.k_t3}, n_jobs=1)
    train_s = time.perf_counter() - t0
    bank = Bank(entries, prep, cfg, fps=fps)
    methods = _Methods(prep, options, fps)
    base_a = _group_baselines(train, lambda t: t.action)
    rows: list[dict[str, Any]] = []
    sex_rows, hits = [], []
    for take in test:
        hits.append(bank.classify_action(take.A)[0] == take.action)
        names = [e.name for e in entries if e.action == take.action]
        if not names:
            continue
        scores = bank.score(take.A, names)
        ranked = sorted(names, key=lambda n: scores[n], reverse=True)
        best, worst = ranked[0], ranked[-1]
        sex_rows.append({"person": p, "sex": take.sex, "action": take.action,
                         "best": best, "best_sex": bank.entries[best].sex,
                         "worst": worst, "worst_sex": bank.entries[worst].sex})
        for which, name in (("best", best), ("worst", worst)):
            combine = which == "best" and top_n > 1
            out = methods.hmm_params(bank.model(name), take, plus=not combine)
            if combine:
                # avhmm+ combines the top-n models for this voice (averaged, GV once on the average).
                out["avhmm+"] = combine_frames([methods.synth(bank.model(n), "avhmm+")
                                                for n in ranked[:top_n]], take.A).markers
            for m in ("avhmm", "avhmm+", "state_means"):
                rows.append(_row("T3", take, m, methods.row(out[m], take), pick=which, model=name))
        for m, b in base_a[take.action].items():
            metrics = methods.row(b.predict(take.A), take)
            for which in ("best", "worst"):
                rows.append(_row("T3", take, m, metrics, pick=which, model=None))
    return {"rows": rows, "sex_rows": sex_rows, "hits": hits, "train_s": train_s,
            "seconds": time.perf_counter() - t_fold}


def _t3(folds: list[dict[str, Any]], sex: dict[str, str], rows: list[dict[str, Any]]) -> dict:
    """T3's results from its folds (``_t3_fold``, in held-out order); the rows join ``rows``."""
    sex_rows, hits = [], []
    for f in folds:
        rows += f["rows"]
        sex_rows += f["sex_rows"]
        hits += f["hits"]
    timing = {"T3_train_s": float(sum(f["train_s"] for f in folds)),
              "T3_total_s": float(sum(f["seconds"] for f in folds))}
    # A (person, action) cell counts for the paper's claim when its best-LL mean beats worst-LL.
    # The headline key is the paper's method; the methods that select a model are reported too.
    # Every held-out take met one candidate (best-LL = worst-LL model): there was no choice to
    # score, so the fractions are undefined (NaN, null in JSON), not a 0 % that reads as a failure.
    no_choice = bool(sex_rows) and all(s["best"] == s["worst"] for s in sex_rows)
    fractions = {}
    for m in ("avhmm", "avhmm+", "state_means"):
        m_cells = _best_worst_cells([r for r in rows if r["table"] == "T3" and r["method"] == m])
        if m == "avhmm":
            cells = m_cells
        fractions[m] = (float(np.mean([c["best_beats_worst"] for c in m_cells]))
                        if m_cells and not no_choice else float("nan"))
    return {"t3_cells": cells, "t3_best_beats_worst_fraction": fractions["avhmm"],
            "t3_best_beats_worst_fraction_by_method": fractions,
            "sex_analysis": sex_analysis(sex_rows, sex), "t3_selection": sex_rows,
            "action_accuracy_unknown_voice": float(np.mean(hits)) if hits else float("nan"),
            "timing": timing}


def sex_analysis(sel: list[dict], sex: dict[str, str]) -> dict[str, Any]:
    """How often the best / worst model for a voice was trained on a same-sex performer."""
    out = {}
    for s in sorted({r["sex"] for r in sel}):
        mine = [r for r in sel if r["sex"] == s]
        out[s] = {"n": len(mine),
                  "best_same_sex": float(np.mean([r["best_sex"] == s for r in mine])),
                  "worst_same_sex": float(np.mean([r["worst_sex"] == s for r in mine]))}
    return out


def _sweep_one(K: int, train, test, prep, params, fps) -> dict[str, Any]:
    t0 = time.perf_counter()
    entries = fit_models(train, "person-action", {**params, "n_states": K}, n_jobs=1)
    models = {(e.person, e.action): e.model for e in entries}
    methods = _Methods(prep, {"avhmm": options_for("avhmm")}, fps)
    errs = [methods.row(methods.synth(models[(t.performer, t.action)], "avhmm")
                        .synthesize_params(t.A), t)["rms_mm"] for t in test]
    # no T1 take to score (one take per performer x action): null, not numpy's empty-mean warning
    return {"K": K, "mean_rms_mm": float(np.mean(errs)) if errs else None, "seconds": time.perf_counter() - t0}


# -- aggregation ---------------------------------------------------------------------------------
def tables(rows: list[dict]) -> dict[str, Any]:
    """Per table and method: cells by action (and person for T1/T3), min/max/mean of take RMS."""
    out: dict[str, Any] = {}
    for table in ("T1", "T2", "T3"):
        for r in (r for r in rows if r["table"] == table):
            key = r["method"] if table != "T3" else f"{r['method']}@{r['pick']}"
            cell = out.setdefault(table, {}).setdefault(key, {}).setdefault(r["action"], {})
            cell.setdefault(r["person"], []).append(r["rms_mm"])
            cell.setdefault("all", []).append(r["rms_mm"])
    for table in out.values():
        for method in table.values():
            for action, people in method.items():
                method[action] = {p: cell_stats(v) for p, v in people.items()}
    return out


def summary(rows: list[dict]) -> dict[str, dict[str, float]]:
    """``summary.<method>.{T1_mean_rms_mm, T2_mean_rms_mm, T3_best_mean_rms_mm, ...}``."""
    out: dict[str, dict[str, float]] = {}
    for m in METHODS:
        s: dict[str, float] = {}
        for table in ("T1", "T2"):
            sel = [r for r in rows if r["table"] == table and r["method"] == m]
            if sel:
                s[f"{table}_mean_rms_mm"] = float(np.mean([r["rms_mm"] for r in sel]))
                s[f"{table}_mean_vel_err_mm_s"] = float(np.mean([r["vel_err_mm_s"] for r in sel]))
        for pick in ("best", "worst"):
            sel = [r for r in rows if r["table"] == "T3" and r["method"] == m and r["pick"] == pick]
            if sel:
                s[f"T3_{pick}_mean_rms_mm"] = float(np.mean([r["rms_mm"] for r in sel]))
                s[f"T3_{pick}_mean_vel_err_mm_s"] = float(np.mean([r["vel_err_mm_s"] for r in sel]))
        out[m] = s
    return out


def per_channel(rows: list[dict], channels: Sequence[str]) -> dict[str, dict[str, dict[str, float]]]:
    """Tracks: ``per_channel.<method>.<T1|T2|T3_best>.<channel>`` = mean over takes of the
    channel's RMS (track units)."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for m in METHODS:
        for key, table, pick in (("T1", "T1", None), ("T2", "T2", None), ("T3_best", "T3", "best")):
            sel = [r["rms_per_channel"] for r in rows if r["table"] == table and r["method"] == m
                   and (pick is None or r.get("pick") == pick) and "rms_per_channel" in r]
            if sel:
                mean = np.mean(sel, axis=0)
                out.setdefault(m, {})[key] = {c: float(v) for c, v in zip(channels, mean)}
    return out


def run_eval(data: str | None = None, protocol: str = "paper", json_path: str | None = None,
             md_path: str | None = None, n_jobs: int = 2, command: str | None = None) -> dict:
    """``nsa eval``: evaluate a data set folder (default: the default corpus) and write the tables."""
    import sys

    from nsa.dataset import Dataset
    from nsa.research.report import write_results

    if data is None:
        from nsa.corpus import default_corpus

        data = default_corpus()
    if protocol not in PROTOCOLS:
        raise InputError(f"unknown protocol {protocol!r}; expected one of {', '.join(PROTOCOLS)}",
                         field="protocol")
    res = evaluate(Dataset.load(data), protocol, n_jobs=n_jobs,
                   progress=lambda msg: print(f"[eval] {msg}", file=sys.stderr, flush=True))
    write_results(res, json_path, md_path, command)
    return res


def evaluate_real_audio(bank: Bank, folder: str | Any, options: SynthOptions | None = None,
                        limit: int | None = None) -> dict[str, Any]:
    """Synthesise from every clip of a folder-per-label audio set (e.g. ../shared/data/nonverbal).

    Reports, per clip and overall: the output is finite, its PCA parameters lie inside the range
    of the bank's training frames, and the bank's action guess (accuracy over the clips whose
    label is one of the bank's actions).
    """
    from pathlib import Path

    from nsa.classify import AUDIO_EXTS
    from nsa.io.audio import load_audio

    folder = Path(folder)
    clips = sorted(p for p in folder.rglob("*") if p.suffix.lower() in AUDIO_EXTS)
    if not clips:
        raise InputError(f"no audio clips ({'/'.join(AUDIO_EXTS)}) found", path=folder)
    if limit and limit < len(clips):  # evenly spaced, so every label folder is visited
        clips = [clips[i] for i in np.linspace(0, len(clips) - 1, limit).astype(int)]
    options = options or options_for("avhmm+")
    V_all = np.concatenate([e.model.train_visual_ for e in bank.entries.values()])
    lo, hi = V_all.min(0), V_all.max(0)
    known = {e.action for e in bank.entries.values()}
    rows = []
    for path in clips:
        label = path.parent.name
        A = bank.audio_features(load_audio(path, bank.sr).samples)
        name, margin = bank.select(A)
        V = bank.synthesizer(name, options).synthesize_params(A)
        X = bank.preprocessor.inverse(V) if len(V) else np.empty((0, 30, 3))
        action = bank.classify_action(A)[0]
        rows.append({"clip": str(path.relative_to(folder)), "label": label, "frames": len(A),
                     "model": name, "margin": margin, "action": action,
                     "far_fraction": far_fraction(bank.model(name), A),
                     "finite": bool(np.isfinite(X).all()),
                     "in_range": bool(((V >= lo - 1e-9) & (V <= hi + 1e-9)).all())})
    scored = [r for r in rows if r["label"] in known]
    confusion: dict[str, dict[str, int]] = {}
    for r in rows:
        confusion.setdefault(r["label"], {}).setdefault(r["action"], 0)
        confusion[r["label"]][r["action"]] += 1
    return {"folder": str(folder), "clips": len(rows),
            "all_finite": all(r["finite"] for r in rows),
            "all_in_range": all(r["in_range"] for r in rows),
            "action_accuracy": float(np.mean([r["action"] == r["label"] for r in scored]))
            if scored else float("nan"),
            "scored_clips": len(scored), "chance": 1.0 / max(1, len(known)),
            "majority_share": max((sum(r["label"] == a for r in scored) for a in known), default=0)
            / max(1, len(scored)),
            "mean_far_fraction": float(np.mean([r["far_fraction"] for r in rows])),
            "confusion": confusion, "rows": rows}


# The candidates measured for avhmm+ (docs/results/eval_dev_sweep.md); the winner went into
# config/model.toml [synth.plus].
PLUS_CANDIDATES: dict[str, SynthOptions] = {
    "paper": PAPER,
    "paper+smooth3": SynthOptions(smooth=3),
    "state z w5 soft2": SynthOptions(context=5, metric="zscore", soft=2.0, beam=64),
    "state z w5 soft2 full": SynthOptions(context=5, metric="zscore", soft=2.0),
    "all z w5 soft2": SynthOptions(context=5, metric="zscore", scope="all", soft=2.0, beam=64),
    "all z w5 soft1": SynthOptions(context=5, metric="zscore", scope="all", soft=1.0, beam=64),
    "all z w5 soft2 b128": SynthOptions(context=5, metric="zscore", scope="all", soft=2.0, beam=128),
    "all z w8 soft2": SynthOptions(context=8, metric="zscore", scope="all", soft=2.0, beam=64),
    "all z w5 soft2 wt0.5": SynthOptions(context=5, metric="zscore", scope="all", soft=2.0, beam=64,
                                         weight=0.5),
}


def select_plus(dataset: Any, variants: dict[str, SynthOptions], top_ns: Sequence[int] = (1, 3),
                k: int = 10, n_jobs: int = 2, seed: int = 0, t3_folds: int | None = None,
                progress: Callable[[str], None] | None = None) -> list[dict[str, Any]]:
    """How ``avhmm+`` was chosen: T1 and T3 mean RMS of candidate options on a development set.

    Run it on a corpus other than the evaluation one (config/model.toml names the seed used), so
    the evaluation tables are not tuned on their own test takes.
    """
    say = progress or (lambda msg: log.info("%s", msg))
    cfg = features_config()
    params = hmm_params({"random_state": seed, "n_states": k})
    raw = dataset.load_takes()
    numbers = {t.take_id: t.record.take for t in raw}
    fps = raw[0].fps
    train_ids = {t.take_id for t in half_split(raw, numbers)[0]}
    prep = fit_preprocessor([t for t in raw if t.take_id in train_ids])
    takes = prepare_takes(raw, prep, cfg)
    train = [t for t in takes if t.take_id in train_ids]
    test = [t for t in takes if t.take_id not in train_ids]
    say(f"select_plus: T1 models (K={k})")
    t1 = {(e.person, e.action): e.model
          for e in fit_models(train, "person-action", params, n_jobs)}
    out: dict[str, dict[str, list[float]]] = {}

    def add(name: str, table: str, value: float) -> None:
        out.setdefault(name, {}).setdefault(table, []).append(value)

    base = _group_baselines(train, lambda t: (t.performer, t.action))
    for t in test:
        for name, b in base[(t.performer, t.action)].items():
            add(name, "T1", rms_mm(prep.inverse(b.predict(t.A)), t.X))
        for name, opts in variants.items():
            V = Synthesizer(t1[(t.performer, t.action)], None, opts).synthesize_params(t.A)
            add(name, "T1", rms_mm(prep.inverse(V), t.X))
    performers = sorted({t.performer for t in raw})
    for p in performers[:t3_folds] if t3_folds else performers:
        say(f"select_plus: T3 fold {p}")
        fprep, ftrain, ftest = held_out_fold(raw, p, cfg)
        entries = fit_models(ftrain, "person-action", params, n_jobs)
        bank = Bank(entries, fprep, cfg, fps=fps)
        fbase = _group_baselines(ftrain, lambda t: t.action)
        for t in ftest:
            names = [e.name for e in entries if e.action == t.action]
            scores = bank.score(t.A, names)
            ranked = sorted(names, key=lambda n: scores[n], reverse=True)
            for name, b in fbase[t.action].items():
                add(name, "T3", rms_mm(fprep.inverse(b.predict(t.A)), t.X))
            for name, opts in variants.items():
                Vs = [Synthesizer(bank.model(n), None, opts).synthesize_params(t.A)
                      for n in ranked[:max(top_ns)]]
                for n in top_ns:
                    add(f"{name} top{n}" if n > 1 else name, "T3",
                        rms_mm(fprep.inverse(np.mean(Vs[:n], 0)), t.X))
    return [{"variant": name, **{f"{tab}_mean_rms_mm": float(np.mean(v)) for tab, v in d.items()},
             "options": variants[name].to_dict() if name in variants else None}
            for name, d in out.items()]


def run_real_audio(folder: str, model: str | None = None, json_path: str | None = None,
                   md_path: str | None = None, command: str | None = None) -> dict[str, Any]:
    """``nsa eval --real-audio DIR``: ``evaluate_real_audio`` with a bank (default: the default bank)."""
    from nsa.research.report import write_real_audio

    bank = Bank.load(model) if model else default_bank()
    res = evaluate_real_audio(bank, folder)
    res["bank"] = model or "default_bank()"
    write_real_audio(res, json_path, md_path, command)
    return res


def run_select_plus(data: str, json_path: str | None = None, md_path: str | None = None,
                    n_jobs: int = 2, command: str | None = None) -> list[dict[str, Any]]:
    """``nsa eval DATA --select-plus``: ``select_plus(PLUS_CANDIDATES)`` on a development set."""
    import sys

    from nsa.dataset import Dataset
    from nsa.research.report import write_select_plus

    rows = select_plus(Dataset.load(data), PLUS_CANDIDATES, n_jobs=n_jobs,
                       progress=lambda msg: print(f"[eval] {msg}", file=sys.stderr, flush=True))
    write_select_plus(rows, data, json_path, md_path, command)
    return rows


def _best_worst_cells(rows: list[dict]) -> list[dict]:
    """Per (person, action): mean RMS with the best- and the worst-LL model, and which is lower."""
    cells = []
    for (p, a) in sorted({(r["person"], r["action"]) for r in rows}):
        sel = [r for r in rows if r["person"] == p and r["action"] == a]
        b = np.mean([r["rms_mm"] for r in sel if r["pick"] == "best"])
        w = np.mean([r["rms_mm"] for r in sel if r["pick"] == "worst"])
        cells.append({"person": p, "action": a, "best_rms_mm": float(b), "worst_rms_mm": float(w),
                      "best_beats_worst": bool(b < w)})
    return cells
