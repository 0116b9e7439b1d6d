"""A cached model is never one the old code made: the default bank's cache key holds the training
code's version and every resolved option, the front-end record holds every setting that changes
features, and the code behind each cached model is fingerprinted under the version constant its
caches key on, so changing the code without bumping (or consciously re-recording) fails here.

Fingerprints ignore docstrings and comments (``ast.unparse`` of the module without docstrings):
a rewording passes, any change to what runs fails.
"""

from __future__ import annotations

import ast
import dataclasses
import hashlib
import json
from pathlib import Path

import pytest

import nsa
import nsa.features as features
import nsa.hmm.train as train
from nsa.features import MfccConfig, check_front_end, front_end_record

ROOT = Path(nsa.__file__).parent

# What each cached model kind is built by, and the constants its cache keys (or its loader) check.
# On a failure: if a model the changed code builds could differ from one the old code built, bump
# the constant (every cache of that kind is rebuilt once); if not (a refactor), record the new
# fingerprint. Either way, record the new (versions, fingerprint) pair below.
CODE = {
    "bank": (("nsa.hmm.train.BANK_VERSION",),
             ("hmm/avhmm.py", "hmm/gauss.py", "hmm/viterbi.py", "hmm/takes.py", "hmm/train.py", "dataset.py",
              "prep/pipeline.py", "prep/align.py", "prep/pca.py", "prep/identity.py", "prep/headframe.py",
              "prep/headpose.py", "prep/markers.py", "prep/tracks.py")),
    "front end": (("nsa.features.FRONT_END_VERSION",), ("features.py",)),
    "classifier": (("nsa.hmm.bank_classifier.CLASSIFIER_VERSION", "nsa.classify_features.CLIP_FEATURES_VERSION",
                    "nsa.classify_structure.STRUCTURE_VERSION"),
                   ("classify.py", "classify_features.py", "classify_structure.py", "hmm/bank_classifier.py")),
    "speech gates": (("nsa.speech_gate.SPEECH_GATE_VERSION", "nsa.speech_gate.PREFIX_GATE_VERSION"),
                     ("speech_gate.py",)),
    "background gate": (("nsa.background_gate.BACKGROUND_GATE_VERSION",),
                        ("background_gate.py", "corpus/backgrounds.py")),
}
RECORDED = {
    "bank": ((1,), "7ecaf456b595"),  # L (session 31): nsa.live.events' floor_dip_s, opt-in (0: the old percentile call, the same floors; no bank trains with it). C (session 29): default_bank keeps a newer nsa's cached bank and trains its own beside it (nsa.paths.load_cached); what it trains is unchanged. M (session 25): a C3D analog take's clipping warning follows warn_clipping (a C3D voice is now relative to the board's full scale; cached banks train on WAVs: unchanged)
    "front end": ((2,), "fc163992dd57"),  # C (session 30): mfcc/digital_silence computed 1024 frames at a time (WINDOW_FRAMES), every value bit for bit the one-call value (tests/nsa/test_features_windowed.py; the paper protocol equal in every error number): no record that computes reads differently. C (session 29): check_layout, the kernel's own refusals run when a record is read (with the file's rate), and NewerFileError for a newer nsa's record: no record that computes reads differently. C (session 28): check_front_end's refusals only (a newer nsa's value, a damaged kind; window checked on reading a record too): every record it reads gives the same config. V (session 27): floors = "relative-gated" added, off ("absolute" and "relative" bit for bit: 32 corpus takes x 5 configs, batch + streaming; on, it is in the record, so its caches get new keys); L (session 27): digital_silence() and StreamingMfcc.silent (marks for the event detector's opt-in mutes; no feature value changes, test_events_mute)
    "classifier": ((2, 5, 1), "d044b803ef70"),  # C (session 33): _cached_clips' "building" line names what each clip cache is for (CLIPS_FOR; log text only, the same clips and keys). L (session 33): with_default_background_gate, the one attach condition of replay, live and synth, and the gate's training message (no classifier changes). L (session 33): the background gate's sizes, one onset prefix per target (one_onset_prefix) and its missing event features computed over the cores (_features_on_cores, the same numbers); its cache keys hold the new constants (no classifier changes). L (session 32): the gate's features file also keyed by SPEECH_GATE_VERSION and CLIP_FEATURES_VERSION (C's medium); the background gate's fit reads and adds its event features to a content-addressed file (fit_with_feature_cache: the same numbers, so the same gate; no classifier changes). C (session 32): scan_folder refuses a label folder named nearly right, skips hidden files; user_other_clips (an --other folder's clips once); clip_mfcc's too-short message; train_from_folder warns of labels with few clips (folder commands only: no cached classifier reads a folder). L (session 32): the opt-in background gate's training sets and cache (bank_classifier: new functions only) and ActionClassifier.gated_by/gate_and_why (gate() decides as before without a background gate; the classifier's file, training and _key unchanged). C (session 29): a newer nsa's cached classifier or clips kept (built beside, nsa.paths.load_cached); the classifier file's front end checked at its own rate on load. C (session 28): AUDIO_EXTS is nsa.io.audio's READ_SUFFIXES (a user's folders take .m4a; no cached classifier reads a folder). L (session 26): clips_path factored out of _cached_clips (same keys); C: check_front_end's rebuild message
    "speech gates": ((3, 1), "891d2fbcf5fe"),
    "background gate": ((2,), "cce78f0108e5"),  # L (session 33): G2, the cheap gate: features without speech_features' own part (dynamic_clip_stats kept), backgrounds generated at 16 kHz (GEN_SR) and resampled, 3-8 s, BACKGROUND_KEY 0xBA67. L (session 32): backgrounds.py imports the channel where used (nsa synth loads no scipy.signal; the same samples). nsa.background_gate, opt-in ([select] background_gate)
}


def _strip_docstrings(tree: ast.AST) -> ast.AST:
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and body \
                and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
                and isinstance(body[0].value.value, str):
            node.body = body[1:] or [ast.Pass()]
    return tree


def fingerprint(paths: tuple[str, ...]) -> str:
    h = hashlib.sha256()
    for rel in paths:
        tree = _strip_docstrings(ast.parse((ROOT / rel).read_text()))
        h.update(f"{rel}\n{ast.unparse(tree)}\n".encode())
    return h.hexdigest()[:12]


def _value(dotted: str) -> object:
    import importlib

    module, name = dotted.rsplit(".", 1)
    return getattr(importlib.import_module(module), name)


@pytest.mark.parametrize("kind", sorted(CODE))
def test_the_code_behind_each_cached_model_changes_only_with_its_version(kind: str) -> None:
    names, paths = CODE[kind]
    versions = tuple(_value(n) for n in names)
    now = fingerprint(paths)
    print(f"{kind}: versions {dict(zip(names, versions))}, fingerprint {now}")
    assert (versions, now) == RECORDED[kind], (
        f"the code that builds the cached {kind} changed (fingerprint {RECORDED[kind][1]} -> {now}) with "
        f"{', '.join(names)} at {versions}: if what it builds could differ, bump the version (its caches "
        f"rebuild once); then record {kind!r}: ({versions if versions != RECORDED[kind][0] else 'the versions'}, "
        f"{now!r}) in RECORDED")


def test_the_fingerprint_sees_code_not_docstrings_or_comments(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    src = '"""Module."""\n\ndef f(x):\n    """Doc."""\n    return x + 1  # why\n'
    monkeypatch.setattr(f"{__name__}.ROOT", tmp_path)
    seen = {}
    for name, text in {"orig": src, "reworded": src.replace("Doc.", "Reworded.").replace("# why", "# because"),
                       "code": src.replace("x + 1", "x + 2")}.items():
        (tmp_path / "m.py").write_text(text)
        seen[name] = fingerprint(("m.py",))
    assert seen["orig"] == seen["reworded"] != seen["code"]


# --- the default bank's key ---------------------------------------------------------------------

@pytest.fixture(scope="module")
def one_take(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from nsa.corpus import make_corpus

    print("[seed] one-take corpus: 0")
    return make_corpus(tmp_path_factory.mktemp("versions") / "c", performers=1, takes=1, seed=0,
                       actions=("laugh",), workers=1)


@pytest.fixture(autouse=True)
def _cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("NSA_CACHE", str(tmp_path / "cache"))


def _with_default(monkeypatch: pytest.MonkeyPatch, cls: type, field: str, value: object) -> None:
    """``cls``'s code default of ``field`` set to ``value`` (as an edit of the code would)."""
    names = [f.name for f in dataclasses.fields(cls)] if dataclasses.is_dataclass(cls) else None
    init = cls.__init__  # type: ignore[misc]
    if names is None:
        import inspect

        names = [p for p in inspect.signature(cls).parameters]
    defaults = list(init.__defaults__)
    defaults[len(defaults) - len(names) + names.index(field)] = value
    monkeypatch.setattr(init, "__defaults__", tuple(defaults))


def test_the_bank_key_changes_with_the_training_code_and_every_resolved_option(
        one_take: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from nsa.hmm.avhmm import AVHMM
    from nsa.prep.pipeline import Preprocessor

    key = train.default_bank_folder(one_take)
    assert train.default_bank_folder(one_take) == key
    edits = {
        "BANK_VERSION": lambda m: m.setattr(train, "BANK_VERSION", train.BANK_VERSION + 1),
        "FRONT_END_VERSION": lambda m: m.setattr(features, "FRONT_END_VERSION", features.FRONT_END_VERSION + 1),
        "DEFAULT_BANK_PARAMS": lambda m: m.setitem(train.DEFAULT_BANK_PARAMS, "n_restarts", 2),
        # code defaults config/model.toml does not set
        "front end default": lambda m: _with_default(m, MfccConfig, "denoise", 0.5),
        "preprocessor default": lambda m: _with_default(m, Preprocessor, "max_components", 7),
        "HMM default, unset in the config": lambda m: _hmm_default_unset_in_config(m, AVHMM),
    }
    for name, edit in edits.items():
        with monkeypatch.context() as m:
            edit(m)
            assert train.default_bank_folder(one_take) != key, name
        assert train.default_bank_folder(one_take) == key, f"{name} undone"
    assert train.default_bank_folder(one_take, seed=1) != key


def _hmm_default_unset_in_config(monkeypatch: pytest.MonkeyPatch, avhmm: type) -> None:
    """config/model.toml without ``[hmm] tol`` (so the AVHMM's code default applies), and that default changed."""
    load = train.load_model_config

    def without_tol() -> dict:
        cfg = json.loads(json.dumps(load()))
        del cfg["hmm"]["tol"]
        return cfg

    monkeypatch.setattr(train, "load_model_config", without_tol)
    _with_default(monkeypatch, avhmm, "tol", 1e-3)


def test_the_bank_key_of_the_config_as_shipped_resolves_every_option() -> None:
    rec = train.training_record()
    assert rec["bank_version"] == train.BANK_VERSION
    assert rec["hmm"]["n_restarts"] == train.DEFAULT_BANK_PARAMS["n_restarts"]
    from nsa.hmm.avhmm import AVHMM
    from nsa.prep.pipeline import Preprocessor
    import inspect

    assert set(rec["hmm"]) == set(inspect.signature(AVHMM).parameters)
    assert set(rec["pca"]) == set(inspect.signature(Preprocessor).parameters)
    assert rec["features"]["front_end"] == features.FRONT_END_VERSION
    json.dumps(rec, allow_nan=False)  # a key, so plain JSON


# --- the front end's record ---------------------------------------------------------------------

def test_a_front_end_default_turned_on_in_the_code_shows_in_the_record_and_not_in_old_files(
        monkeypatch: pytest.MonkeyPatch) -> None:
    old_file = front_end_record(MfccConfig())  # a file made with every later option off
    assert "denoise" not in old_file
    _with_default(monkeypatch, MfccConfig, "denoise", 0.5)
    now = MfccConfig()
    assert now.denoise == 0.5
    assert front_end_record(now)["denoise"] == 0.5  # so every cache keyed on the record changes
    assert check_front_end(old_file).denoise == 0.0  # the old file ran without it

