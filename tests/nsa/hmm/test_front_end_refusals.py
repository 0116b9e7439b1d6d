"""A model file of another audio front end is refused in one line that names the file and says the
one command that rebuilds THAT file: a bank `nsa train` (an adapted bank: then `nsa adapt` again), a
classifier `nsa detect train`, a profile `nsa enroll`. A file made by a newer nsa (a later front-end
version, or an option this nsa does not know) says so and to upgrade, instead of "retrain" or a
list of every option name. Files are written as nsa writes them (records re-signed), as a user who
upgrades, downgrades or is sent a colleague's file has them."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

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
