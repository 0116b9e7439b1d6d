"""Issue 9's open set as a user meets it: what the shipped defaults (no profile, no ``--model``,
no ``--detector``) do with every clip of ``../shared/data/nonverbal``, the real coughs and sighs
included (never trained on: the default classifier learns from the synthetic voice world and the
bank's takes alone, ``nsa.hmm.bank_classifier``).

Each clip is segmented and chosen as ``nsa replay`` does (``tools/real_voices.py``'s
``choose_events``: the live detector's settings, the default classifier, the world-adapted default
bank); its outcome is the first animated event's action, or "none" when nothing was animated (a
rejected non-target). Writes ``docs/results/classifier_open_set_shipped.json`` (counts per label,
no per-clip rows: they would name the recordings):

* ``per_label``: for each folder label, how many clips came out as each action or "none";
* ``rejected``: per non-target label the fraction not animated; ``false_rejection``: the fraction
  of laugh/cry/sneeze/yawn clips not animated; ``target_accuracy``: the fraction right;
* ``classes``: the default classifier's classes; ``clip_features``: its feature version;
* ``speech_gate``: the speech gate's alpha and limit (None: none); ``speech_files``: per speech
  recording of ``--speech`` (``../shared/data/ema``: read sentences) what came out ("none": nothing
  animated).

``--nontarget-gate VARIANT``: the default classifier with a cough-and-sigh gate
(``nsa.nontarget_gate``, ``train_nontarget_gate``) of ``tools/nontarget_open_set.py``'s ``VARIANTS``
attached after its speech gate, as replay would use it were it the default (for measuring before
shipping); its settings are recorded under ``nontarget_gate``.

``--background-gate``: the default classifier with the background gate (``nsa.background_gate``,
``default_background_gate`` of the world-adapted bank, as ``nsa replay`` attaches it) attached, as
replay uses it when config/live.toml ``[select] background_gate`` is on (it is attached then
without the flag too); its settings are recorded under ``background_gate`` (None: none).

``--speech-gate ALPHA``: the default classifier with a speech gate at ALPHA
(``nsa.hmm.bank_classifier.train_speech_gate``) attached, as replay would use it were it the
default (for measuring before shipping; with the shipped gate, pass nothing); ``--gate-worlds``:
the world versions of its non-speech targets (default: the gate's default, the shipped world).

    .venv/bin/python tools/open_set_shipped.py [--folder ../shared/data/nonverbal] [--speech-gate 0.01]
        [--gate-worlds 4 7 8] [--out ...]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--folder", default=str(ROOT.parent / "shared" / "data" / "nonverbal"))
    ap.add_argument("--out", default=str(ROOT / "docs" / "results" / "classifier_open_set_shipped.json"))
    ap.add_argument("--speech", default=str(ROOT.parent / "shared" / "data" / "ema"),
                    help="a folder of speech recordings (*_audio.wav) that must animate nothing")
    ap.add_argument("--speech-gate", type=float, default=None, metavar="ALPHA")
    ap.add_argument("--gate-worlds", type=int, nargs="+", default=None, metavar="VERSION")
    ap.add_argument("--nontarget-gate", default=None, metavar="VARIANT")
    ap.add_argument("--background-gate", action="store_true",
                    help="attach the background gate (attached anyway when config/live.toml turns it on)")
    args = ap.parse_args(argv)
    from real_voices import _clips, choose_events

    from nsa.classify import CLIP_FEATURES_VERSION
    from nsa.corpus.voice_world import WORLD_VERSION
    from nsa.hmm.bank_classifier import default_classifier
    from nsa.hmm.train import default_bank
    from nsa.hmm.world_bank import world_adapted
    from nsa.io.atomic import write_text
    from nsa.io.audio import load_audio
    from nsa.live.config import LiveConfig
    from nsa.markers import ACTIONS
    from nsa.parallel import bound_thread_pools
    from nsa.speech_gate import SPEECH_GATE_VERSION

    bound_thread_pools()  # as the CLI runs
    t0 = time.perf_counter()
    load0 = os.getloadavg()
    folder = Path(args.folder)
    bank = default_bank()
    clf = default_classifier(bank)
    if args.speech_gate is not None and clf is not None:
        from nsa.hmm.bank_classifier import SPEECH_GATE_WORLDS, train_speech_gate

        worlds = tuple(args.gate_worlds) if args.gate_worlds else SPEECH_GATE_WORLDS
        clf.with_speech_gate(train_speech_gate(bank, alpha=args.speech_gate, worlds=worlds))
    by_source = None
    if args.nontarget_gate is not None and clf is not None:
        from nontarget_open_set import VARIANTS

        from nsa.hmm.bank_classifier import train_nontarget_gate

        alpha, fs, c, by_source, speakers = VARIANTS[args.nontarget_gate]
        clf.with_nontarget_gate(train_nontarget_gate(bank, speakers, alpha=alpha, feature_set=fs, c=c,
                                                     by_source=by_source))
    gate = clf.speech_gate_ if clf is not None else None
    ntg = clf.nontarget_gate_ if clf is not None else None
    wbank = world_adapted(bank)
    detect = dict(LiveConfig.load().detect)
    bgg = None
    if clf is not None and (args.background_gate or LiveConfig.load().background_gate):
        from nsa.hmm.bank_classifier import default_background_gate

        bgg = default_background_gate(wbank)  # the bank nsa replay attaches it with (bank_and_classifier's)
        clf.with_background_gate(bgg)
    label_now = [""]
    bg_gated: dict[str, int] = {}  # events the background gate took, by the clip's folder label (it applies: a count)
    if bgg is not None:
        ask = bgg.is_background

        def counted(A: np.ndarray, label: str | None = None) -> bool:
            hit = ask(A, label)
            if hit:
                bg_gated[label_now[0]] = bg_gated.get(label_now[0], 0) + 1
            return hit

        bgg.is_background = counted  # type: ignore[method-assign]
    got: dict[str, list[str]] = {}
    for r in _clips(folder):
        label_now[0] = r["label"]
        action, _ = choose_events(wbank, load_audio(folder / r["file"], bank.sr).samples, clf, detect)
        got.setdefault(r["label"], []).append(action)
    speech_files = {}
    for f in sorted(Path(args.speech).glob("*_audio.wav")):
        label_now[0] = "speech"
        speech_files[f.name] = choose_events(wbank, load_audio(f, bank.sr).samples, clf, detect)[0]
    targets = [(lab, a) for lab, v in got.items() if lab in ACTIONS for a in v]
    res = {"data": f"{folder.name}: {sum(map(len, got.values()))} clips",
           "machine": f"{platform.machine()} {os.cpu_count()} cores, shared",
           "classes": list(clf.classes_) if clf is not None else [], "clip_features": CLIP_FEATURES_VERSION,
           "world_version": WORLD_VERSION,
           "speech_gate": None if gate is None else {"alpha": gate.alpha, "limit": gate.limit_,
                                                     "version": SPEECH_GATE_VERSION, "worlds": args.gate_worlds},
           "nontarget_gate": None if ntg is None else {
               "variant": args.nontarget_gate, "by_source": by_source, "alpha": ntg.alpha,
               "feature_set": ntg.feature_set, "c": ntg.c,
               "limits": {k: g.limits_ for k, g in ntg.gates_.items()}},
           "background_gate": None if bgg is None else {"alpha": bgg.alpha, "limit": bgg.limit_,
                                                        "limits": dict(getattr(bgg, "limits_", {})),
                                                        "events_gated_by_label": bg_gated},
           "speech_files": speech_files,
           "per_label": {lab: {a: v.count(a) for a in sorted(set(v))} for lab, v in sorted(got.items())},
           "rejected": {lab: float(np.mean([a == "none" for a in v])) for lab, v in sorted(got.items())
                        if lab not in ACTIONS},
           "false_rejection": float(np.mean([a == "none" for _, a in targets])),
           "target_accuracy": float(np.mean([a == lab for lab, a in targets])),
           "seconds": time.perf_counter() - t0, "load_average": {"start": load0, "end": os.getloadavg()}}
    print(json.dumps(res, indent=1))
    write_text(Path(args.out), json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
