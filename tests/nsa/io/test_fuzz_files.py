"""Fuzzing the other loaders (mocap formats, the data set manifest, the artefact files): mutated
valid files and random bytes give a documented error (nsa.errors) or a result, never a traceback,
a hang or a crash. bench/bench_fuzz.py runs 2000 cases per loader; here 50."""

from __future__ import annotations

import pytest

CASES = 50


@pytest.mark.parametrize("name", ["c3d", "qualisys_tsv", "marker_csv", "tracks_csv", "vicon_csv", "motive_csv", "trc"])
def test_mocap_readers_survive_fuzzing(fuzz, assert_clean, name, seed) -> None:
    assert_clean(fuzz.fuzz(name, CASES, seed=seed))


def test_manifest_survives_fuzzing(fuzz, assert_clean, seed) -> None:
    assert_clean(fuzz.fuzz("manifest", CASES, seed=seed))


@pytest.mark.parametrize("name", ["model", "bank", "classifier", "retarget"])
def test_artefact_files_survive_fuzzing(fuzz, assert_clean, name, seed) -> None:
    # Every array and the record are hashed: a damaged artefact is refused, never half-loaded.
    assert_clean(fuzz.fuzz(name, CASES, seed=seed), reaches_parser=False)


@pytest.mark.parametrize("name", ["model_content", "bank_content", "classifier_content", "retarget_content"])
def test_artefact_contents_behind_the_hashes_survive_fuzzing(fuzz, assert_clean, name, seed) -> None:
    """Record values and arrays edited and the hashes recomputed: the loaders' own checks of
    shapes, types and values answer (found: 0-d arrays, float labels, lists for tables, arrays
    that do not fit the RBF)."""
    assert_clean(fuzz.fuzz(name, CASES, seed=seed))


def test_an_absurd_marker_value_behind_the_hashes_is_refused_at_once(fuzz, tmp_path) -> None:
    """Found by the content fuzz: a source neutral of -3.6e265 mm (hashes recomputed) made
    Retarget.load hang in the warp fit."""
    from nsa.errors import ModelFileError
    from nsa.retarget import Retarget

    path = fuzz._make_retarget(tmp_path)
    doc = fuzz._encode_arrayfile(path)
    doc["arrays"]["source_neutral"] = doc["arrays"]["source_neutral"].copy()
    doc["arrays"]["source_neutral"][0, 0] = -3.590895718887335e265
    fuzz._decode_arrayfile(doc, path)
    with pytest.raises(ModelFileError, match="source_neutral: marker coordinates beyond"):
        Retarget.load(path)
