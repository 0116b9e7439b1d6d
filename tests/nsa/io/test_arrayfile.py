"""nsa.io.arrayfile: round trip, and every kind of damage refused with the file named."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import array_shapes, arrays, floating_dtypes, integer_dtypes

from nsa.errors import InputError, ModelFileError
from nsa.io.arrayfile import load_arrays, read_kind, save_arrays

KIND = "nsa-test"


def _arrays(rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {"a": rng.normal(size=(4, 3)), "b.c": np.arange(5, dtype=np.int32),
            "flag": np.array([True, False])}


@pytest.fixture
def saved(tmp_path: Path, rng: np.random.Generator) -> Path:
    return save_arrays(tmp_path / "x.npz", KIND, 3, _arrays(rng), {"name": "x", "n": np.int64(4)})


def rewrite_arrayfile(path: Path, meta_edit=None, arrays_edit=None, redigest: bool = True,
                      rehash: bool = False) -> None:
    """Rewrite an arrayfile with ``arrays_edit(arrays)`` then ``meta_edit(record)`` applied in
    place; ``rehash`` records the edited arrays' hashes and ``redigest`` the record's digest (a
    forger who rewrites consistently)."""
    from nsa.io.arrayfile import array_sha256

    with np.load(path, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    meta = json.loads(bytes(data.pop("__meta__")).decode())
    if arrays_edit:
        arrays_edit(data)
    if rehash:
        meta["arrays"] = {k: {"shape": list(v.shape), "dtype": v.dtype.str, "sha256": array_sha256(v)}
                          for k, v in data.items()}
    if meta_edit:
        meta_edit(meta)
    if redigest:
        body = {k: v for k, v in meta.items() if k != "digest"}
        meta["digest"] = hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()
    np.savez(path, **data, __meta__=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8))


def test_round_trip(saved: Path, rng: np.random.Generator) -> None:
    record, data = load_arrays(saved, KIND, 3, required=("a",))
    want = _arrays(np.random.default_rng(12345))
    assert set(data) == set(want)
    for k in want:
        np.testing.assert_array_equal(data[k], want[k])
        assert data[k].dtype == want[k].dtype
    assert record["name"] == "x" and record["n"] == 4 and record["format"] == KIND
    assert read_kind(saved) == KIND
    assert load_arrays(saved, KIND, {2, 3})[0]["format_version"] == 3


@pytest.mark.parametrize("damage, field, message", [
    (dict(meta_edit=lambda m: m.update(format="nsa-other")), "format", "expected a nsa-test file"),
    (dict(meta_edit=lambda m: m.update(format_version=2)), "format_version", "format_version 3"),
    (dict(meta_edit=lambda m: m.update(name="y"), redigest=False), "digest", "modified"),
    (dict(arrays_edit=lambda a: a.pop("a")), "arrays", "missing or unexpected"),
    (dict(arrays_edit=lambda a: a.update(extra=np.zeros(1))), "arrays", "missing or unexpected"),
    (dict(arrays_edit=lambda a: a.update(a=a["a"] + 1e-12)), "a", "recorded hash"),
    (dict(arrays_edit=lambda a: a.update(a=a["a"].astype(np.float32))), "a", "recorded hash"),
    (dict(arrays_edit=lambda a: a.update(a=a["a"].reshape(3, 4))), "a", "recorded hash"),
])
def test_damage_is_refused_naming_file_and_field(saved: Path, damage, field, message) -> None:
    rewrite_arrayfile(saved, **damage)
    with pytest.raises(ModelFileError) as e:
        load_arrays(saved, KIND, 3)
    assert e.value.path == str(saved) and e.value.field == field and message in str(e.value)


@pytest.mark.parametrize("newer", [4, 9])
def test_a_later_format_version_says_made_by_a_newer_nsa(saved: Path, newer: int) -> None:
    """A file of a later layout (a newer nsa's; a user who downgraded) says so and to upgrade, in one
    line, not "refit" alone as if it were an old one; an older or a non-number version does not."""
    rewrite_arrayfile(saved, meta_edit=lambda m: m.update(format_version=newer))
    with pytest.raises(ModelFileError) as e:
        load_arrays(saved, KIND, {2, 3})
    msg = str(e.value)
    assert e.value.field == "format_version" and str(saved) in msg and len(msg.splitlines()) == 1
    assert f"made by a newer nsa ({KIND} format_version {newer}; this one reads 2 or 3): upgrade nsa" in msg
    for other in (1, "4", True, None):
        rewrite_arrayfile(saved, meta_edit=lambda m, v=other: m.update(format_version=v))
        with pytest.raises(ModelFileError) as e:
            load_arrays(saved, KIND, {2, 3})
        assert "newer" not in str(e.value) and f"got {other!r}" in str(e.value)


def test_missing_required_array_and_not_arrayfiles(saved: Path, tmp_path: Path) -> None:
    with pytest.raises(ModelFileError, match=r"missing arrays \['z'\]"):
        load_arrays(saved, KIND, 3, required=("a", "z"))
    with pytest.raises(ModelFileError, match="no such thing file"):
        load_arrays(tmp_path / "absent.npz", KIND, 3, what="thing file")
    np.savez(tmp_path / "plain.npz", x=np.zeros(2))
    with pytest.raises(ModelFileError, match="no metadata record"):
        load_arrays(tmp_path / "plain.npz", KIND, 3)
    assert read_kind(tmp_path / "plain.npz") is None
    (tmp_path / "text.npz").write_text("hello")
    with pytest.raises(ModelFileError, match="not a readable"):
        load_arrays(tmp_path / "text.npz", KIND, 3)
    assert read_kind(tmp_path / "text.npz") is None
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(ModelFileError, match="not a readable"):
        load_arrays(tmp_path / "obj.npy", KIND, 3)


def test_bad_inputs_to_save_and_atomic_failure(saved: Path) -> None:
    before = saved.read_bytes()
    with pytest.raises(InputError, match="object arrays"):
        save_arrays(saved, KIND, 3, {"o": np.array([None, 1], dtype=object)})
    with pytest.raises(InputError, match="reserved"):
        save_arrays(saved, KIND, 3, {"a": np.zeros(1)}, {"arrays": 1})
    assert saved.read_bytes() == before
    assert [p.name for p in saved.parent.iterdir()] == [saved.name]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_any_truncation_or_byte_flip_is_refused(saved: Path, data) -> None:
    raw = saved.read_bytes()
    if data.draw(st.booleans(), label="truncate"):
        cut = data.draw(st.integers(0, len(raw) - 1), label="keep")
        bad = raw[:cut]
    else:
        i = data.draw(st.integers(0, len(raw) - 1), label="at")
        bad = bytearray(raw)
        bad[i] ^= data.draw(st.integers(1, 255), label="xor")
        bad = bytes(bad)
    saved.write_bytes(bad)
    try:
        record, arrays = load_arrays(saved, KIND, 3)
    except ModelFileError as e:
        assert e.path == str(saved)
    else:
        # A flip in bytes zip does not read (padding, unused header fields) may load: then the
        # content must be exactly what was written.
        want = _arrays(np.random.default_rng(12345))
        assert all(np.array_equal(arrays[k], want[k]) for k in want) and record["name"] == "x"
    finally:
        saved.write_bytes(raw)


@settings(max_examples=30, deadline=None)
@given(a=arrays(st.one_of(floating_dtypes(), integer_dtypes()), array_shapes(min_dims=0, max_dims=3)))
def test_any_numeric_array_round_trips(tmp_path_factory, a: np.ndarray) -> None:
    path = tmp_path_factory.mktemp("af") / "a.npz"
    save_arrays(path, KIND, 1, {"a": a}, compress=False)
    _, data = load_arrays(path, KIND, 1)
    assert data["a"].dtype == a.dtype and data["a"].shape == a.shape
    np.testing.assert_array_equal(data["a"], a)
