"""A cache that cannot be created (read-only or missing HOME, a bad NSA_CACHE) is a one-line error
naming what to set, not a traceback."""

from __future__ import annotations

from pathlib import Path

import pytest

from nsa.errors import OutputError
from nsa.paths import cache_dir


def test_an_unwritable_nsa_cache_names_the_variable(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    monkeypatch.setenv("NSA_CACHE", str(blocker / "nsa"))  # under a file: fails even as root
    with pytest.raises(OutputError, match="NSA_CACHE=.*set NSA_CACHE to a writable folder"):
        cache_dir()


def test_no_home_says_to_set_nsa_cache(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("NSA_CACHE", raising=False)

    def no_home() -> Path:
        raise RuntimeError("Could not determine home directory.")

    monkeypatch.setattr(Path, "home", staticmethod(no_home))
    with pytest.raises(OutputError, match=r"~/.cache/nsa .*home directory.*set NSA_CACHE"):
        cache_dir()


def test_nsa_cache_is_used_as_given(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("NSA_CACHE", str(tmp_path / "c d é"))
    assert cache_dir() == tmp_path / "c d é" and cache_dir().is_dir()
