"""Where the project's embedded defaults and caches live."""

from __future__ import annotations

import os
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parents[1]
CONFIG_DIR = PROJECT_ROOT / "config"
DEFAULT_RIG = CONFIG_DIR / "rig.toml"


def cache_dir() -> Path:
    """Cache for the default corpus and model bank: ``$NSA_CACHE`` or ``~/.cache/nsa``."""
    root = os.environ.get("NSA_CACHE")
    path = Path(root) if root else Path.home() / ".cache" / "nsa"
    path.mkdir(parents=True, exist_ok=True)
    return path


def user_config_dir() -> Path:
    """The user's own settings (active profile, calibration of the shipped rig): ``$NSA_CONFIG``,
    else ``$XDG_CONFIG_HOME/nsa`` (default ``~/.config/nsa``). Not created here."""
    root = os.environ.get("NSA_CONFIG")
    if root:
        return Path(root)
    return Path(os.environ.get("XDG_CONFIG_HOME") or Path.home() / ".config") / "nsa"


def shared_data_dir() -> Path:
    """``../shared/data`` beside the checkout (real recordings for tests; may be absent)."""
    return Path(os.environ.get("NSA_SHARED_DATA", PROJECT_ROOT.parent / "shared" / "data"))
