"""Model files: a save/load round-trip gives the same model, and damaged files are refused."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nsa.errors import ModelFileError
from nsa.hmm.modelfile import load_model, read_model_file, save_model
from tests.nsa.io.test_arrayfile import rewrite_arrayfile


@pytest.fixture
def saved(tmp_path, chain_model, tiny_preprocessor):
    path = tmp_path / "m.npz"
    save_model(path, chain_model, tiny_preprocessor, {"name": "chain", "action": "laugh"})
    return path


def test_round_trip_gives_the_same_model(saved, chain_model, chain_data, tiny_preprocessor):
    model, prep, meta = load_model(saved)
    assert meta == {"name": "chain", "action": "laugh"}
    for k in chain_model._ARRAYS:
        np.testing.assert_array_equal(getattr(model, k), getattr(chain_model, k), err_msg=k)
    A = chain_data[2][0][1]
    assert model.score(A) == chain_model.score(A)
    np.testing.assert_array_equal(model.decode(A), chain_model.decode(A))
    V = np.zeros((3, tiny_preprocessor.n_components_))
    np.testing.assert_array_equal(prep.inverse(V), tiny_preprocessor.inverse(V))
    with np.load(saved, allow_pickle=False) as z:  # numbers only: loads without pickle
        assert all(z[k].dtype != object for k in z.files)


def _rewrite(path, change):
    """Rewrite the npz with ``change(dict_of_arrays)`` applied, keeping the original metadata."""
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    change(arrays)
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


def test_tampered_array_is_refused(saved):
    def bump(a):
        a["hmm.means_"] = a["hmm.means_"] + 1e-6
    _rewrite(saved, bump)
    with pytest.raises(ModelFileError, match=r"hmm\.means_.*hash"):
        load_model(saved)


def test_tampered_metadata_is_refused(saved):
    def edit(a):
        meta = json.loads(bytes(a["__meta__"]).decode())
        meta["params"]["n_states"] = 3
        a["__meta__"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    _rewrite(saved, edit)
    with pytest.raises(ModelFileError, match="digest"):
        load_model(saved)


def test_removed_array_is_refused(saved):
    _rewrite(saved, lambda a: a.pop("hmm.labels_"))
    with pytest.raises(ModelFileError, match="labels_"):
        load_model(saved)


@pytest.mark.parametrize("keep", [0.0, 0.3, 0.9, 0.999])
def test_truncated_file_is_refused(saved, keep):
    data = saved.read_bytes()
    saved.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(ModelFileError, match=str(saved.name)):
        load_model(saved)


def test_other_format_version_is_refused(saved):
    rewrite_arrayfile(saved, lambda m: m.update(format_version=99))
    with pytest.raises(ModelFileError, match="format_version"):
        read_model_file(saved)


def test_not_a_model_file_is_refused(tmp_path):
    plain = tmp_path / "plain.npz"
    np.savez(plain, x=np.zeros(3))
    with pytest.raises(ModelFileError, match="metadata"):
        load_model(plain)
    with pytest.raises(ModelFileError, match="no such model file"):
        load_model(tmp_path / "absent.npz")
    (tmp_path / "text.npz").write_text("hello")
    with pytest.raises(ModelFileError, match="not a readable model file"):
        load_model(tmp_path / "text.npz")


def test_failed_save_leaves_the_old_file(saved, chain_model):
    before = saved.read_bytes()

    class Broken:
        def to_arrays(self):
            raise RuntimeError("disk full")
    with pytest.raises(RuntimeError):
        save_model(saved, chain_model, Broken())
    assert saved.read_bytes() == before
    assert [p.name for p in saved.parent.iterdir()] == [saved.name]


def test_inconsistent_shapes_are_refused(saved):
    """A consistently re-hashed file whose arrays disagree is caught by the model's validate()."""
    def edit(a):
        a["hmm.transmat_"] = a["hmm.transmat_"][:, :3]
    rewrite_arrayfile(saved, arrays_edit=edit, rehash=True)
    with pytest.raises(ModelFileError, match="transmat_"):
        load_model(saved)
