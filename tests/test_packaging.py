"""nsa installed from a built wheel (not run from the checkout) finds every embedded default.

The wheel is built offline from a copy of the checkout's sources (so no build/ or egg-info lands in
the tree), then unpacked and imported from another working directory with an empty HOME: every
config file the code opens (nsa.paths.CONFIG_DIR and the accessors on it) must come from the wheel.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from nsa.paths import CONFIG_DIR, PROJECT_ROOT

SOURCES = ("pyproject.toml", "setup.py", "README.md", "nsa", "robot", "sim", "config")

# Run inside the unpacked wheel: every accessor the code opens a default through, loaded.
PROBE = """
import json, sys
import nsa, nsa.paths
from nsa.config import MODEL_CONFIG, load_model_config
from nsa.live.config import LIVE_CONFIG, LiveConfig
from nsa.prep.markers import MAPPINGS_DIR, known_mappings
from nsa.retarget_tracks import ARKIT_MAP, load_tracks_map
from robot.config import load_rig
import sim.rig
load_model_config(); LiveConfig.load(); load_tracks_map(); rig = load_rig(); maps = known_mappings()
print(json.dumps({"nsa": nsa.__file__, "config_dir": str(nsa.paths.CONFIG_DIR),
                  "opened": [str(p) for p in (MODEL_CONFIG, LIVE_CONFIG, ARKIT_MAP, rig.path, MAPPINGS_DIR)],
                  "mappings": len(maps), "assets": str(sim.rig.ASSET_DIR)}))
"""


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("setuptools", minversion="77")  # the SPDX license string (pyproject.toml)
    src, out = tmp_path_factory.mktemp("src"), tmp_path_factory.mktemp("dist")
    for name in SOURCES:
        p = PROJECT_ROOT / name
        if p.is_dir():
            shutil.copytree(p, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy(p, src / name)
    done = subprocess.run([sys.executable, "-c", f"from setuptools import build_meta; "
                           f"print(build_meta.build_wheel({str(out)!r}))"],
                          cwd=src, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-3000:]
    return out / done.stdout.strip().splitlines()[-1]


def test_the_wheel_holds_every_file_of_config(wheel: Path) -> None:
    names = set(zipfile.ZipFile(wheel).namelist())
    shipped = sorted(p.relative_to(CONFIG_DIR).as_posix() for p in CONFIG_DIR.rglob("*") if p.is_file())
    assert "rig.toml" in shipped and "mappings/ema_haskins.toml" in shipped
    missing = [f for f in shipped if f"nsa/_config/{f}" not in names]
    assert not missing, f"config files not in {wheel.name}: {missing}"
    assets = sorted(p.relative_to(PROJECT_ROOT).as_posix() for p in (PROJECT_ROOT / "sim" / "assets").rglob("*")
                    if p.is_file() and "__pycache__" not in p.parts)
    assert "sim/assets/face_rig/face_rig.xml" in assets
    assert not [a for a in assets if a not in names], f"sim assets not in {wheel.name}"


def test_an_unpacked_wheel_reads_its_own_defaults_from_elsewhere(wheel: Path, tmp_path: Path) -> None:
    site, elsewhere, home = tmp_path / "site", tmp_path / "elsewhere", tmp_path / "home"
    for d in (elsewhere, home):
        d.mkdir()
    zipfile.ZipFile(wheel).extractall(site)
    env = {**os.environ, "PYTHONPATH": str(site), "HOME": str(home)}
    for var in ("NSA_CONFIG", "NSA_CACHE", "XDG_CONFIG_HOME"):
        env.pop(var, None)
    done = subprocess.run([sys.executable, "-c", PROBE], cwd=elsewhere, env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-3000:]
    seen = json.loads(done.stdout.strip().splitlines()[-1])
    assert Path(seen["nsa"]).is_relative_to(site), seen  # the wheel's nsa, not the checkout's
    assert Path(seen["config_dir"]) == site / "nsa" / "_config"
    for opened in seen["opened"]:
        assert Path(opened).is_relative_to(site / "nsa" / "_config"), opened
    assert seen["mappings"] == len(list(CONFIG_DIR.glob("mappings/*.toml")))
    assert Path(seen["assets"]).is_relative_to(site)


def test_the_wheel_carries_the_version_nsa_reports(wheel: Path) -> None:
    """pyproject.toml reads the version from nsa/__init__.py: the built wheel, `nsa --version` and
    every document's `nsa_version` say the same."""
    import nsa

    meta = next(n for n in zipfile.ZipFile(wheel).namelist() if n.endswith(".dist-info/METADATA"))
    lines = zipfile.ZipFile(wheel).read(meta).decode().splitlines()
    assert f"Version: {nsa.__version__}" in lines and f"-{nsa.__version__}-" in wheel.name
