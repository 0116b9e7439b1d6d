"""docs/results/enroll.md: what an enrolment profile changes, measured.

1. An unseen synthetic performer (a performer seed the bank never saw) heard through the
   corpus's channel model: enrolled with 3 takes per action (``nsa enroll --from``), tested on
   5 other takes per action: action accuracy and marker RMS against the generator's ground
   truth, with the profile and without (the shipped path: the bank's likelihoods decide).
2. Real recordings (``../shared/data/nonverbal``): a profile enrolled on a speaker-disjoint half,
   tested on the other half: action accuracy over laugh/cry/sneeze/yawn, ``other`` rejection
   (cough, sigh) and the out-of-distribution fraction, with the profile and without.

Run: ``.venv/bin/python tools/enroll_results.py [--bank FILE] [--quick]``.
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from nsa.markers import ACTIONS  # noqa: E402

NOISE_RMS = 1e-3


def synthetic_voice(folder: str | Path, perf_index: int, seed: int, takes: range, *,
                    channel: str = "world", sr: int = 48000, fps: int = 60,
                    room_s: float = 4.0, speech_s: float = 6.0) -> dict[str, Any]:
    """Write one synthetic performer's takes as an enrolment folder (DIR/<action>/*.wav, a room
    take of background noise, and speech-shaped babble as ``speech``); returns the takes'
    ground-truth markers by file name (lab frame, mm)."""
    from nsa.corpus.channel import babble
    from nsa.corpus.make import TakeSpec, generate_take
    from nsa.io.audio import save_audio

    folder = Path(folder)
    truth: dict[str, Any] = {}
    for action in ACTIONS:
        for k in takes:
            spec = TakeSpec(perf_index=perf_index, action=action, take=k, seed=seed, fps=fps, sr=sr,
                            noise_mm=0.0, dropouts=0.0, channel=channel)
            audio, markers, _ = generate_take(spec)
            name = f"{action}/{spec.take_id}.wav"
            save_audio(folder / name, audio, sr)
            truth[name] = markers
    rng = np.random.default_rng([seed, perf_index, 0xE])
    save_audio(folder / "room" / "room_01.wav", rng.normal(0, NOISE_RMS, int(room_s * sr)).astype(np.float32), sr)
    speech = 0.1 * babble(int(speech_s * sr), sr, rng, talkers=1) + rng.normal(0, NOISE_RMS, int(speech_s * sr))
    save_audio(folder / "speech" / "speech_01.wav", speech.astype(np.float32), sr)
    return truth


def enroll_folder(folder: str | Path, bank: Any, output: str | Path, name: str) -> Any:
    """``nsa enroll --from FOLDER`` as a function (no terminal): the profile."""
    import io

    from nsa.app.enroll import FileFeed, Session, folder_prompts, make_profile
    from nsa.live.config import LiveConfig

    detect = dict(LiveConfig.load().detect)
    clips, prompts = folder_prompts(folder)
    session = Session(bank, detect, out=io.StringIO())
    results = session.run(FileFeed(clips, bank.sr), prompts)
    return make_profile(results, bank, output, name=name, base_detect=detect).profile


def _choose(bank: Any, samples: np.ndarray, profile: Any) -> tuple[np.ndarray, dict[str, Any], Any]:
    """What ``nsa replay`` does with the clip: with the profile's bank and classifier, or without;
    and the bank that synthesised."""
    from nsa.live.config import LiveConfig
    from nsa.live.replay import synthesize_clip

    if profile is None:
        return (*synthesize_clip(bank, samples), bank)
    if not hasattr(profile, "_bank"):  # loaded (and its hash checked) once
        profile._bank = profile.load_bank()
    return (*synthesize_clip(profile._bank, samples, profile.classifier, LiveConfig.load().bank_weight),
            profile._bank)


def _outcome(info: dict[str, Any]) -> dict[str, Any]:
    """A replayed clip's result: the first animated event's action ("none": nothing animated),
    and the frame-weighted out-of-distribution fraction of its events."""
    evs = info.get("events", [])
    frames = np.array([e["end_s"] - e["start_s"] for e in evs])
    ood = float(np.sum(frames * [e["ood_fraction"] for e in evs]) / frames.sum()) if evs and frames.sum() else 0.0
    return {"action": info["action"], "model": info["model"], "confidence": info["confidence"],
            "events": len(evs), "far_fraction": ood}


def synthetic_experiment(bank: Any, work: Path, *, perf_index: int = 9, seed: int = 101,
                         n_enroll: int = 3, n_test: int = 5) -> dict[str, Any]:
    from nsa.io.audio import load_audio

    enroll = work / "synthetic_enroll"
    synthetic_voice(enroll, perf_index, seed, range(n_enroll))
    test_dir = work / "synthetic_test"
    truth = synthetic_voice(test_dir, perf_index, seed, range(n_enroll, n_enroll + n_test))
    t0 = time.perf_counter()
    profile = enroll_folder(enroll, bank, work / "synthetic_profile.npz", f"P{perf_index + 1:02d} seed {seed}")
    enroll_s = time.perf_counter() - t0
    prep = bank.preprocessor
    # The unseen performer's identity shift from all their test frames (as the evaluation's T3
    # does for a held-out performer): the ground truth needs it, the models never see it.
    aligned = {k: prep.align(m)[0] for k, m in truth.items()}
    offset = prep.offset_for("unseen", np.concatenate(list(aligned.values())))
    rows = []
    for name, al in aligned.items():
        x = load_audio(test_dir / name, bank.sr).samples
        gt = al + offset[None]
        row: dict[str, Any] = {"clip": name, "label": name.split("/")[0]}
        for tag, prof in (("without", None), ("with", profile)):
            markers, info, b = _choose(bank, x, prof)
            # The output carries the synthesised head motion and the truth is aligned (head pose
            # out): align the output the same way, so the RMS measures the face, not the head.
            face = prep.align(markers)[0]
            n = min(len(face), len(gt))
            row[tag] = {**_outcome(info),
                        "rms_mm": float(np.sqrt(((face[:n] - gt[:n]) ** 2).sum(-1).mean()))}
        rows.append(row)
    return {"performer": f"P{perf_index + 1:02d}", "seed": seed, "channel": "world",
            "enroll_takes_per_action": n_enroll, "test_takes_per_action": n_test,
            "enroll_seconds": enroll_s, "profile_report": profile.report, "adapted": profile.adapted,
            "detect": profile.detect, "summary": _summary(rows), "rows": rows}


def _summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    acts = [r for r in rows if r["label"] in ACTIONS]
    others = [r for r in rows if r["label"] not in ACTIONS]
    for tag in ("without", "with"):
        s: dict[str, Any] = {}
        if acts:
            s["action_accuracy"] = float(np.mean([r[tag]["action"] == r["label"] for r in acts]))
            s["per_action"] = {a: float(np.mean([r[tag]["action"] == a for r in acts if r["label"] == a]))
                               for a in ACTIONS if any(r["label"] == a for r in acts)}
            if all("rms_mm" in r[tag] for r in acts):
                s["rms_mm"] = float(np.mean([r[tag]["rms_mm"] for r in acts]))
        if others:
            s["other_rejection"] = float(np.mean([r[tag]["action"] in ("none", "other") for r in others]))
        s["ood_fraction"] = float(np.mean([r[tag]["far_fraction"] for r in rows]))
        s["clips"] = len(rows)
        out[tag] = s
    return out


def speaker_halves(folder: Path) -> tuple[list[tuple[str, str]], list[tuple[str, str]]]:
    """(file, label) of the clips in two speaker-disjoint halves: speakers sorted by name, every
    other one to each half."""
    with (folder / "manifest.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    speakers = sorted({r["speaker"] for r in rows})
    first = set(speakers[::2])
    a = [(r["file"], r["label"]) for r in rows if r["speaker"] in first]
    b = [(r["file"], r["label"]) for r in rows if r["speaker"] not in first]
    return a, b


def real_experiment(bank: Any, work: Path, folder: Path) -> dict[str, Any]:
    from nsa.io.audio import load_audio

    half_a, half_b = speaker_halves(folder)
    enroll = work / "real_enroll"
    for file, _ in half_a:  # links, not copies: the recordings stay in ../shared/data
        dst = enroll / file
        dst.parent.mkdir(parents=True, exist_ok=True)
        if not dst.exists():
            dst.symlink_to(folder / file)
    t0 = time.perf_counter()
    profile = enroll_folder(enroll, bank, work / "real_profile.npz", "nonverbal half A")
    enroll_s = time.perf_counter() - t0
    rows = []
    for file, label in half_b:
        x = load_audio(folder / file, bank.sr).samples
        # no file names: the recordings' licences allow testing, not redistributing what names them
        row: dict[str, Any] = {"label": label}
        for tag, prof in (("without", None), ("with", profile)):
            _, info, b = _choose(bank, x, prof)
            row[tag] = _outcome(info)
        rows.append(row)
    return {"folder": str(folder), "enroll_clips": len(half_a), "test_clips": len(half_b),
            "enroll_speakers": len({f.split("/")[-1].split("_")[0] for f, _ in half_a}),
            "enroll_seconds": enroll_s, "adapted": profile.adapted, "detect": profile.detect,
            "profile_report": _without_file_names(profile.report), "summary": _summary(rows), "rows": rows}


def _without_file_names(report: dict[str, Any]) -> dict[str, Any]:
    """The profile's report with the real clips' file names taken out ("yawn take 2 (X.wav)" ->
    "yawn take 2"): the recordings' licences allow testing, not redistributing what names them."""
    return json.loads(re.sub(r" \([^()\"]*\.wav\)", "", json.dumps(report)))


def _row(tag: str, m: dict[str, Any], extra: str) -> str:
    """One results row: accuracy, per-action recall, ``extra`` (the table's own column), OOD."""
    return (f"| {tag} profile | {_pct(m['action_accuracy'])} | "
            + " | ".join(_pct(m["per_action"].get(a)) for a in ACTIONS)
            + f" | {extra} | {_pct(m['ood_fraction'])} |")


def _pct(v: Any) -> str:
    return "" if v is None else f"{100 * v:.0f} %"


def to_markdown(res: dict[str, Any], command: str, machine: str) -> str:
    """docs/results/enroll.md from the results JSON."""
    syn, real = res["synthetic"], res.get("real")
    lines = ["# What an enrolment profile changes", "",
             f"Made by `{command}` ({machine}). Base bank: `{res['bank']}` ({res['bank_models']} models). "
             "\"Without\" is the shipped path (`nsa replay` with no profile: the bank's likelihoods choose "
             "the action and the model); \"with\" is `nsa replay` with the profile (its classifier chooses "
             "the action, `other` is not animated, its MAP-adapted bank picks the model and synthesises). "
             "Per-clip rows: `docs/results/enroll.json`.", "",
             f"## Unseen synthetic performer ({syn['performer']}, performer seed {syn['seed']}, corpus channel "
             f"model `{syn['channel']}`)", "",
             f"Enrolled with `nsa enroll --from` on {syn['enroll_takes_per_action']} takes per action plus a room "
             f"take and speech-shaped babble (as `other`); tested on {syn['test_takes_per_action']} other takes "
             f"per action. Marker RMS against the generator's ground truth (aligned, the performer's identity "
             f"shift from all their test frames, as T3 does), the output aligned the same way (its synthesised "
             f"head motion removed, so the RMS measures the face). Enrolment took {syn['enroll_seconds']:.0f} s.", "",
             "| | action accuracy | laugh | cry | sneeze | yawn | marker RMS (mm) | OOD fraction |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    lines += [_row(tag, syn["summary"][tag], f"{syn['summary'][tag]['rms_mm']:.2f}") for tag in ("without", "with")]
    cv = syn["profile_report"]["cv"]
    lines += ["", "The speaker's own leave-one-take-out accuracy, as the session reports it: "
              + ", ".join(f"{a} {_pct(r['accuracy'])}" for a, r in cv["per_action"].items())
              + f" (overall {_pct(cv['accuracy'])})."]
    if real:
        lines += ["", "## Real recordings (`../shared/data/nonverbal`, speaker-disjoint halves)", "",
                  f"Speakers sorted by id, every other one to the enrolment half: {real['enroll_clips']} clips "
                  f"enrolled (`nsa enroll --from`, cough and sigh as `other`, no room take: the default "
                  f"thresholds), {real['test_clips']} clips of the other speakers tested. `other` rejection: "
                  "the share of coughs and sighs that animate nothing (no event, or every event `other`). "
                  "OOD fraction: frames no state of the event's model would produce once in a million "
                  "(`far_fraction`, per event as `nsa replay --json` reports it, frame-weighted). "
                  f"Enrolment took {real['enroll_seconds']:.0f} s.", "",
                  "| | action accuracy | laugh | cry | sneeze | yawn | `other` rejection | OOD fraction |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- |"]
        lines += [_row(tag, real["summary"][tag], _pct(real["summary"][tag].get("other_rejection")))
                  for tag in ("without", "with")]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    import logging
    import tempfile

    from nsa.hmm.bank import Bank
    from nsa.paths import shared_data_dir

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bank", help="base bank (default: the demo's default bank, 4x4 corpus)")
    ap.add_argument("--json", default=str(ROOT / "docs" / "results" / "enroll.json"))
    ap.add_argument("--work", help="folder for the takes and profiles (default: a temporary one)")
    ap.add_argument("--md", default=str(ROOT / "docs" / "results" / "enroll.md"))
    ap.add_argument("--md-from", metavar="JSON", help="only write the Markdown from an earlier run's JSON")
    ap.add_argument("--machine", default="2 shared cores, under load from other sessions")
    args = ap.parse_args(argv)
    from nsa.io.atomic import write_text

    command = "python tools/enroll_results.py" + (f" --bank {args.bank}" if args.bank else "")
    if args.md_from:
        write_text(args.md, to_markdown(json.loads(Path(args.md_from).read_text()), command, args.machine))
        return 0
    logging.basicConfig(level=logging.WARNING)
    if args.bank:
        bank, bank_name = Bank.load(args.bank), args.bank
    else:
        from nsa.hmm.train import default_bank

        bank, bank_name = default_bank(performers=4, takes=4), "default_bank(performers=4, takes=4)"
    work = Path(args.work or tempfile.mkdtemp(prefix="nsa-enroll-"))
    t0 = time.perf_counter()
    res: dict[str, Any] = {"bank": bank_name, "bank_models": len(bank),
                           "synthetic": synthetic_experiment(bank, work)}
    real = shared_data_dir() / "nonverbal"
    if real.is_dir():
        res["real"] = real_experiment(bank, work, real)
    res["seconds"] = time.perf_counter() - t0
    from nsa.io.jsonable import json_default

    write_text(args.json, json.dumps(res, indent=1, default=json_default))
    write_text(args.md, to_markdown(res, command, args.machine))
    print(json.dumps({k: v["summary"] for k, v in res.items() if isinstance(v, dict) and "summary" in v},
                     indent=1, default=json_default))
    return 0


if __name__ == "__main__":
    sys.exit(main())
