"""Front-end settings that every option's own check passes but the feature kernel refuses at the
file's sample rate (a band above that rate's Nyquist frequency, numcep above nfilt, nfft shorter
than the window, a window shorter than the hop, filters too narrow for nfft, a band upside down)
are refused when the file is read, naming the file and the field, not at the first frame without
the file's name (session 28's Left list). config/model.toml's [features] likewise."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nsa.errors import InputError, ModelFileError
from nsa.features import MfccConfig, check_front_end, front_end_record, mfcc
from nsa.io.arrayfile import META_KEY, save_arrays

BAD = {  # each passes MfccConfig.from_mapping, and the kernel refuses it at 48 kHz, 60 fps
    "highfreq": ({"highfreq": 30000.0}, "features.highfreq"),
    "numcep": ({"numcep": 24, "nfilt": 20}, "features.numcep"),
    "nfft": ({"nfft": 256}, "features.nfft"),
    "win_s": ({"win_s": 0.002}, "features.win_s"),
    "nfilt": ({"nfilt": 400, "numcep": 13}, "features.nfilt"),
    "band": ({"lowfreq": 5000.0, "highfreq": 4000.0}, "features.lowfreq"),
}


@pytest.fixture(scope="module")
def files(small_bank, tmp_path_factory) -> dict[str, Path]:
    from nsa.classify import ActionClassifier

    out = tmp_path_factory.mktemp("layout")
    rng = np.random.default_rng(0)
    X = [rng.normal(size=(40, 13)) + 3 * (i % 2) for i in range(8)]
    clf = ActionClassifier(features=small_bank.features, calibrate=False, max_false_reject=0.0).fit(
        X, ["laugh", "cry"] * 4)
    return {"bank": small_bank.save(out / "bank.npz"), "classifier": clf.save(out / "clf.npz")}


def _rewritten(src: Path, dst: Path, edit: dict[str, Any]) -> Path:
    """The file as a (newer or hand-edited) nsa would have written it: the record re-signed."""
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files if k != META_KEY}
        record = json.loads(bytes(z[META_KEY]).decode())
    kind, version = record.pop("format"), record.pop("format_version")
    record.pop("arrays"), record.pop("digest")
    record["features"] = {**record["features"], **edit}
    return save_arrays(dst, kind, version, arrays, record, compress=False)


def _load(kind: str, path: Path) -> Any:
    if kind == "bank":
        from nsa.hmm.bank import Bank

        return Bank.load(path)
    from nsa.classify import ActionClassifier

    return ActionClassifier.load(path)


@pytest.mark.parametrize("kind", ["bank", "classifier"])
@pytest.mark.parametrize("case", sorted(BAD))
def test_a_file_whose_settings_this_nsa_cannot_compute_is_refused_on_load(kind, case, files, tmp_path) -> None:
    edit, field = BAD[case]
    path = _rewritten(files[kind], tmp_path / f"{case}.npz", edit)
    with pytest.raises(ModelFileError) as e:
        _load(kind, path)
    msg = str(e.value)
    print(msg)
    assert msg.startswith(f"{path}: {field}: front-end settings this nsa cannot compute at 48000 Hz, 60 fps (")
    assert len(msg.splitlines()) == 1 and "upgrade nsa" in msg
    assert ("nsa train" in msg) if kind == "bank" else ("nsa detect train" in msg)


rates = st.sampled_from([8000, 11025, 16000, 22050, 32000, 44100, 48000, 96000])
edits = st.fixed_dictionaries({}, optional={
    "highfreq": st.one_of(st.none(), st.floats(200.0, 60000.0)),
    "lowfreq": st.floats(0.0, 9000.0),
    "numcep": st.integers(1, 40), "nfilt": st.integers(1, 80),
    "nfft": st.one_of(st.none(), st.sampled_from([128, 256, 512, 1024, 2048, 4096])),
    "win_s": st.one_of(st.none(), st.floats(0.001, 0.08)),
})


@settings(max_examples=150, deadline=None)
@given(sr=rates, fps=st.sampled_from([25.0, 30.0, 50.0, 60.0, 100.0]), edit=edits)
def test_what_the_load_refuses_is_exactly_what_the_first_frame_would(sr, fps, edit) -> None:
    """No file refused that would compute, none read that would not: the check on load and the
    kernel agree over rates, frame rates and settings."""
    rec = {**front_end_record(MfccConfig()), **edit}
    try:
        cfg = MfccConfig.from_mapping({k: v for k, v in rec.items() if k != "front_end"})
    except InputError:
        return  # refused by the options' own checks (tested elsewhere)
    try:
        mfcc(np.zeros(sr // 5, np.float64), sr, fps, config=cfg)
        computes = True
    except InputError:
        computes = False
    try:
        check_front_end(rec, "f.npz", "retrain it", sr, fps)
        reads = True
    except ModelFileError as e:
        assert str(e).startswith("f.npz: features"), e
        reads = False
    assert reads == computes, (sr, fps, edit)


def test_a_malformed_rate_is_left_to_the_records_own_check() -> None:
    cfg = replace(MfccConfig(), highfreq=30000.0)
    rec = front_end_record(cfg)
    for sr in (None, 0, -1, "48000", 48000.5, True):
        # no rate to check against: only the rate-free combinations, and no crash on the rate
        check_front_end(rec, "f.npz", "retrain it", sr, 60.0)


def test_model_toml_with_numcep_above_nfilt_names_the_file(tmp_path) -> None:
    from nsa.config import MODEL_CONFIG, load_model_config

    text = MODEL_CONFIG.read_text()
    assert "[features]" in text
    for extra, field in (("numcep = 30\nnfilt = 20\n", "features.numcep"),
                         ("lowfreq = 4000.0\nhighfreq = 3000.0\n", "features.lowfreq")):
        path = tmp_path / "model.toml"
        lines = [ln for ln in text.splitlines() if not ln.split("=")[0].strip() in
                 {ln2.split("=")[0].strip() for ln2 in extra.splitlines()}]
        out = "\n".join(lines).replace("[features]\n", "[features]\n" + extra, 1)
        path.write_text(out)
        with pytest.raises(InputError) as e:
            load_model_config(path)
        assert str(e.value).startswith(f"{path}: {field}: "), str(e.value)
    load_model_config(MODEL_CONFIG)  # the shipped file reads
