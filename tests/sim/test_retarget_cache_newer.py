"""The default retarget's cache file made by a newer nsa (a later nsa-retarget format_version):
kept, and this nsa fits and then reads its own copy beside it (``nsa.paths.own_copy``), as the
other caches do; before, every replay, live and sim play said "made by a newer nsa" and stopped."""

from __future__ import annotations

import json

import numpy as np

from nsa.io.arrayfile import META_KEY, save_arrays
from nsa.paths import own_copy
from sim.rig import fit_retarget

HYPER = dict(kernels=("thin_plate_spline",), smoothings=(0.0,), neighbors=(None,), variances=(0.9999,))
SEED = 7


def test_a_newer_nsas_cached_retarget_is_kept_and_this_nsa_uses_its_own(face_rig, tmp_path, monkeypatch) -> None:
    import sim.rig as simrig

    print(f"[seed] {SEED}")
    fitted = []

    def small_fit(rig, **kw):  # the real fit, on fewer poses
        fitted.append(1)
        return fit_retarget(rig, n_samples=200, seed=SEED, **kw, **HYPER)

    monkeypatch.setattr(simrig, "cache_dir", lambda: tmp_path)
    monkeypatch.setattr(simrig, "fit_retarget", small_fit)
    path = simrig.default_retarget_path(face_rig.config, face_rig.model_path)
    small_fit(face_rig).save(tmp_path / "src.npz")
    with np.load(tmp_path / "src.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files if k != META_KEY}
        record = json.loads(bytes(z[META_KEY]).decode())
    kind = record.pop("format")
    for k in ("format_version", "arrays", "digest"):
        record.pop(k)
    save_arrays(path, kind, 99, arrays, record, compress=False)   # as a newer nsa wrote it
    before, fitted[:] = path.read_bytes(), []
    for _ in range(2):
        ret = simrig.default_retarget()
        assert ret.servo_names_ == face_rig.servo_names
    assert fitted == [1], "fitted again: its own copy was not read"
    assert path.read_bytes() == before and own_copy(path).is_file()
