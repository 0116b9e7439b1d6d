"""A model file of another audio front end is refused in one line that names the file and says the
one command that rebuilds THAT file: a bank `nsa train` (an adapted bank: then `nsa adapt` again), a
classifier `nsa detect train`, a profile `nsa enroll`. A file made by a newer nsa (a later front-end
version, an option this nsa does not know, or a value of a known option it does not know: a later
`floors` name) says so and to upgrade, instead of "retrain" or a list of every option name; a value
no nsa writes (another type, a non-finite number) is a damaged record. Files are written as nsa writes them (records re-signed), as a user who
upgrades, downgrades or is sent a colleague's file has them."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nsa.errors import ModelFileError
from nsa.features import FRONT_END_VERSION, MfccConfig, front_end_record
from nsa.io.arrayfile import META_KEY, save_arrays

KINDS = ("bank", "classifier")


@pytest.fixture(scope="module")
def files(small_bank, tmp_path_factory) -> dict[str, Path]:
    """A bank file and a classifier file of this front end."""
    from nsa.classify import ActionClassifier

    out = tmp_path_factory.mktemp("refusals")
    rng = np.random.default_rng(0)
    X = [rng.normal(size=(40, 13)) + 3 * (i % 2) for i in range(8)]
    clf = ActionClassifier(features=small_bank.features, calibrate=False, max_false_reject=0.0).fit(
        X, ["laugh", "cry"] * 4)
    return {"bank": small_bank.save(out / "bank.npz"), "classifier": clf.save(out / "clf.npz")}


def _rewritten(src: Path, dst: Path, edit: Any) -> Path:
    import json

    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files if k != META_KEY}
        record = json.loads(bytes(z[META_KEY]).decode())
    kind, version = record.pop("format"), record.pop("format_version")
    record.pop("arrays"), record.pop("digest")
    record["features"] = edit(dict(record["features"]))
    return save_arrays(dst, kind, version, arrays, record, compress=False)


def _load(kind: str, path: Path) -> Any:
    if kind == "bank":
        from nsa.hmm.bank import Bank

        return Bank.load(path)
    from nsa.classify import ActionClassifier

    return ActionClassifier.load(path)


REBUILD = {"bank": "nsa train", "classifier": "nsa detect train"}


@pytest.mark.parametrize("kind", KINDS)
def test_an_older_front_end_names_the_command_that_rebuilds_this_file(kind, files, tmp_path) -> None:
    old = _rewritten(files[kind], tmp_path / "old.npz", lambda f: {k: v for k, v in f.items() if k != "front_end"})
    with pytest.raises(ModelFileError, match="front end 1.*retrain") as e:
        _load(kind, old)
    msg = str(e.value)
    print(msg)
    assert len(msg.splitlines()) == 1 and str(old) in msg and "features" in msg
    assert REBUILD[kind] in msg
    # not the other kind's command too
    assert ("detect" not in msg) if kind == "bank" else ("nsa train" not in msg.replace("nsa detect train", ""))
    if kind == "bank":
        assert "nsa adapt" in msg  # an adapted bank is rebuilt by adapting the retrained bank again


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("newer", ["version", "option"])
def test_a_newer_nsas_file_says_upgrade(kind, newer, files, tmp_path) -> None:
    if newer == "version":
        edit = lambda f: {**f, "front_end": FRONT_END_VERSION + 1}  # noqa: E731
    else:
        edit = lambda f: {**f, "spectral_tilt_db": 3.0}  # noqa: E731
    path = _rewritten(files[kind], tmp_path / "newer.npz", edit)
    with pytest.raises(ModelFileError) as e:
        _load(kind, path)
    msg = str(e.value)
    print(msg)
    assert len(msg.splitlines()) == 1 and str(path) in msg and "features" in msg
    assert "newer nsa" in msg and "upgrade" in msg and REBUILD[kind] in msg
    if newer == "option":
        assert "spectral_tilt_db" in msg and "numcep" not in msg  # the unknown one, not every known name
        assert len(msg) < 300


def test_a_profile_of_a_newer_nsa_says_upgrade_or_re_enroll(tmp_path) -> None:
    """The profile's own check (``nsa.profile``) words the same refusal for a person: re-enroll."""
    from nsa.features import check_front_end
    from nsa.profile import REENROLL

    rec = {**front_end_record(MfccConfig()), "spectral_tilt_db": 3.0}
    with pytest.raises(ModelFileError, match="newer nsa.*upgrade.*nsa enroll"):
        check_front_end(rec, path=tmp_path / "p.npz", rebuild=REENROLL)


# --- a value of a known option that this nsa does not know: a newer nsa's file, not a damaged one ---
# The options whose values this nsa refuses (MfccConfig.from_mapping), each with values a newer nsa
# could write: another name of a named option, a range a later version widens.
_KNOWN_NAMES = {"floors": ("absolute", "relative", "relative-gated"), "energy": ("floor", "absolute"),
                "cmvn": ("event", "none"), "window": ("hamming", "rect")}
_NEWER_VALUES: dict[str, Any] = {
    **{key: st.text(min_size=1, max_size=40).filter(lambda v, known=known: v not in known)
       for key, known in _KNOWN_NAMES.items()},
    **{key: st.floats(max_value=-1e-6, min_value=-1e6) for key in ("level_floor_db", "denoise", "dereverb_rt60",
                                                                     "enhance_floor_db")}}
# One value per option, for the file kinds (a file per example would be slow)
_NEWER_EXAMPLES = {"floors": "relative-gated-v5", "energy": "band-relative", "cmvn": "utterance",
                   "window": "hann", "level_floor_db": -6.0}


def _says_newer(msg: str, path: Any, key: str, value: Any, rebuild: str) -> None:
    assert len(msg.splitlines()) == 1 and str(path) in msg
    assert "made by a newer nsa" in msg and "upgrade nsa" in msg and rebuild in msg
    assert f"{key} = {value!r}" in msg  # the option and the value, as the record holds them
    assert "unreadable" not in msg and len(msg) < 400


@settings(max_examples=60, deadline=None)
@given(data=st.data(), key=st.sampled_from(sorted(_NEWER_VALUES)))
def test_an_unknown_value_of_a_known_option_says_made_by_a_newer_nsa(data, key) -> None:
    from nsa.features import check_front_end

    value = data.draw(_NEWER_VALUES[key], label=key)
    rec = {**front_end_record(MfccConfig()), key: value}
    with pytest.raises(ModelFileError) as e:
        check_front_end(rec, path="bank.npz", rebuild="retrain it (nsa train DATA -o FILE)")
    _says_newer(str(e.value), "bank.npz", key, value, "nsa train DATA -o FILE")


def _wrong_kinds(kind: Any) -> st.SearchStrategy[Any]:
    """Values no nsa writes for an option of this field type: another JSON kind, a non-finite number."""
    import typing

    kinds = typing.get_args(kind) or (kind,)
    others = [st.booleans(), st.lists(st.integers(), max_size=2), st.dictionaries(st.text(max_size=3), st.integers(),
                                                                                   max_size=1)]
    if type(None) not in kinds:
        others.append(st.none())
    if str in kinds:
        others += [st.integers(), st.floats()]
    else:
        others += [st.text(max_size=5), st.sampled_from([float("nan"), float("inf"), -float("inf")])]
        if float not in kinds:  # a whole-number option (numcep, nfilt, nfft, ceplifter)
            others.append(st.floats(allow_nan=False, allow_infinity=False))
    return st.one_of(others)


@settings(max_examples=80, deadline=None)
@given(data=st.data(), key=st.sampled_from(sorted(asdict(MfccConfig()))))
def test_a_value_of_the_wrong_kind_is_a_damaged_record_not_a_newer_nsas(data, key) -> None:
    import typing

    from nsa.features import check_front_end

    value = data.draw(_wrong_kinds(typing.get_type_hints(MfccConfig)[key]), label=key)
    rec = {**front_end_record(MfccConfig()), key: value}
    with pytest.raises(ModelFileError) as e:
        check_front_end(rec, path="bank.npz", rebuild="retrain it (nsa train DATA -o FILE)")
    msg = str(e.value)
    assert len(msg.splitlines()) == 1 and "bank.npz" in msg and f"features.{key}" in msg
    assert "unreadable front-end settings" in msg and "newer" not in msg and "nsa train" in msg


@pytest.fixture(scope="module")
def more_files(small_bank, files, tmp_path_factory) -> dict[str, Path]:
    """An adapted bank (`nsa adapt`), rewritten like the bank; a one-model file and a profile are
    written with the edited record directly (``_file_of``)."""
    from nsa.hmm.adapt import adapt_bank_features

    out = tmp_path_factory.mktemp("refusals_more")
    rng = np.random.default_rng(1)
    adapted = adapt_bank_features(small_bank, [(rng.normal(size=(60, 13)), "laugh")])
    assert adapted.adaptation is not None
    return {"adapted bank": adapted.save(out / "adapted.npz")}


def _one_model_file(small_bank, path: Path, features: dict[str, Any]) -> Path:
    from nsa.hmm.modelfile import save_model

    name = small_bank.names[0]
    e = small_bank.entries[name]
    return save_model(path, e.model, small_bank.preprocessor,
                      {"name": name, "action": e.action, "person": e.person, "features": features})


def _profile_file(files, folder: Path, features: dict[str, Any]) -> Path:
    import shutil

    from nsa.classify import ActionClassifier
    from nsa.profile import Profile

    folder.mkdir(parents=True, exist_ok=True)
    shutil.copy(files["bank"], folder / "p.bank.npz")
    clf = ActionClassifier.load(files["classifier"])
    return Profile(name="p", classifier=clf, features=features, bank_file="p.bank.npz").save(folder / "p.npz")


ALL_KINDS = ("bank", "adapted bank", "one-model file", "classifier", "profile")
ALL_REBUILD = {**REBUILD, "adapted bank": "nsa adapt", "one-model file": "nsa train", "profile": "nsa enroll"}


def _file_of(kind: str, small_bank, files, more_files, tmp_path: Path, edit: Any) -> Path:
    if kind in files:
        return _rewritten(files[kind], tmp_path / "edited.npz", edit)
    if kind in more_files:
        return _rewritten(more_files[kind], tmp_path / "edited.npz", edit)
    features = edit(front_end_record(small_bank.features))
    if kind == "one-model file":
        return _one_model_file(small_bank, tmp_path / "one.npz", features)
    return _profile_file(files, tmp_path / "profile", features)


def _load_any(kind: str, path: Path) -> Any:
    if kind in ("bank", "adapted bank", "one-model file"):
        return _load("bank", path)
    if kind == "profile":
        from nsa.profile import Profile

        return Profile.load(path)
    return _load(kind, path)


@pytest.mark.parametrize("kind", ALL_KINDS)
@pytest.mark.parametrize("key", sorted(_NEWER_EXAMPLES))
def test_every_file_kind_with_a_newer_value_says_upgrade(kind, key, small_bank, files, more_files, tmp_path) -> None:
    value = _NEWER_EXAMPLES[key]
    path = _file_of(kind, small_bank, files, more_files, tmp_path, lambda f: {**f, key: value})
    with pytest.raises(ModelFileError) as e:
        _load_any(kind, path)
    print(e.value)
    _says_newer(str(e.value), path, key, value, ALL_REBUILD[kind])


@pytest.mark.parametrize("kind", ALL_KINDS)
def test_every_file_kind_with_a_damaged_value_says_unreadable(kind, small_bank, files, more_files, tmp_path) -> None:
    path = _file_of(kind, small_bank, files, more_files, tmp_path, lambda f: {**f, "floors": 3})
    with pytest.raises(ModelFileError) as e:
        _load_any(kind, path)
    msg = str(e.value)
    print(msg)
    assert len(msg.splitlines()) == 1 and str(path) in msg and "features.floors" in msg
    assert "unreadable front-end settings" in msg and "newer" not in msg and ALL_REBUILD[kind] in msg


def test_cache_list_with_a_newer_nsas_bank_says_upgrade(files, tmp_path, monkeypatch, capsys) -> None:
    """`nsa cache list --model BANK` opens the bank (to name its classifier's entry): a newer nsa's
    bank is refused as that, in one line, not as a damaged file (nothing listed, nothing removed)."""
    from nsa.cli import main

    monkeypatch.setenv("NSA_CACHE", str(tmp_path / "cache"))
    path = _rewritten(files["bank"], tmp_path / "newer.npz", lambda f: {**f, "floors": "relative-gated-v5"})
    capsys.readouterr()
    assert main(["cache", "list", "--model", str(path)]) == 1
    err = capsys.readouterr().err.strip()
    print(err)
    _says_newer(err, path, "floors", "relative-gated-v5", "nsa train")
