"""Where the project's embedded defaults and caches live."""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TypeVar

try:
    import fcntl
except ImportError:  # Windows: no advisory locks here; concurrent first runs may build twice
    fcntl = None  # type: ignore[assignment]

log = logging.getLogger(__name__)

PROJECT_ROOT = Path(__file__).resolve().parents[1]


def _config_dir() -> Path:
    """The embedded defaults (model.toml, live.toml, rig.toml, arkit_map.toml, mappings/).

    One source: the checkout's ``config/``. A built wheel ships that folder as the data-only
    package ``nsa._config`` (setup.py), so an installed nsa finds it beside this file; a checkout
    (editable install or run in place) has no ``nsa/_config`` and reads ``config/`` itself."""
    packaged = Path(__file__).resolve().parent / "_config"
    return packaged if packaged.is_dir() else PROJECT_ROOT / "config"


CONFIG_DIR = _config_dir()
DEFAULT_RIG = CONFIG_DIR / "rig.toml"


def cache_dir() -> Path:
    """Cache for the default corpus and model bank: ``$NSA_CACHE`` or ``~/.cache/nsa``."""
    root = os.environ.get("NSA_CACHE")
    try:
        path = Path(root) if root else Path.home() / ".cache" / "nsa"
        path.mkdir(parents=True, exist_ok=True)
    except (OSError, RuntimeError) as e:  # a read-only or missing HOME (containers, service users)
        from nsa.errors import OutputError

        where = f"NSA_CACHE={root}" if root else "~/.cache/nsa"
        raise OutputError(f"cannot create the cache folder {where} ({e.strerror if isinstance(e, OSError) else e}); "
                          "set NSA_CACHE to a writable folder", path=getattr(e, "filename", None)) from e
    return path


@contextlib.contextmanager
def build_lock(target: Path) -> Iterator[None]:
    """Hold the lock on building the cached ``target`` (``.NAME.lock`` beside it): a second nsa
    process that needs the same default waits here, says so, then finds it built (the caller
    checks again under the lock) instead of building it twice. The lock file stays (removing
    it would let a third process lock a file the second still waits on)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        f = open(target.parent / f".{target.name}.lock", "a+")
    except OSError as e:
        if e.errno not in (errno.EACCES, errno.EPERM, errno.EROFS):
            raise
        # a read-only cache (a container's pre-built one): nothing can be built into it, so there
        # is nothing to wait for; loading what it holds must still work
        log.debug("%s: read-only cache, no build lock", target.parent)
        yield
        return
    with f:
        if fcntl is not None:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                f.seek(0)
                holder = f.read().strip() or "?"
                log.info("waiting for another nsa process (pid %s) to finish building %s", holder, target)
                started = time.monotonic()
                fcntl.flock(f, fcntl.LOCK_EX)
                log.info("%s: the other process finished (waited %.0f s)", target.name, time.monotonic() - started)
            f.seek(0)
            f.truncate()
            f.write(str(os.getpid()))
            f.flush()
        yield  # closing the file releases the lock, also when the process dies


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


T = TypeVar("T")


def own_copy(path: Path) -> Path:
    """Where this nsa keeps its own build of a cache entry whose file at ``path`` a newer nsa made:
    beside it, named by this nsa's version (``bank.npz`` -> ``bank.nsa-0.33.0.npz``)."""
    from nsa import __version__

    return path.with_name(f"{path.stem}.nsa-{__version__}{path.suffix}")


def load_cached(path: Path, load: Callable[[Path], T], what: str) -> tuple[T | None, Path]:
    """(what the cache holds for ``path``, loaded; or None: build it, and where to save the build).
    A damaged file or an older nsa's is built over at ``path``. A newer nsa's file (``NewerFileError``)
    is kept, and this nsa reads and builds its own copy beside it (``own_copy``): building over it
    would make that nsa find an older file in its cache and rebuild in turn, each run undoing the
    other's work; two copies cost one build each, once. Call it under ``build_lock(path)``."""
    from nsa.errors import ModelFileError, NewerFileError

    if path.exists():
        try:
            return load(path), path
        except NewerFileError as e:
            mine = own_copy(path)
            log.info("cached %s was made by a newer nsa (%s): kept; this nsa uses its own copy %s", what, e, mine.name)
            if not mine.exists():
                return None, mine
            try:
                return load(mine), mine
            except ModelFileError as e2:
                log.warning("cached %s unusable (%s); rebuilding", what, e2)
                return None, mine
        except ModelFileError as e:
            log.warning("cached %s unusable (%s); rebuilding", what, e)
    return None, path
