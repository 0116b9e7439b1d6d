"""What the cache (``nsa.paths.cache_dir()``) holds, and removing what this nsa's defaults cannot use.

Every cached entry is keyed by what made it (generator and bank versions, the front end's record,
config/model.toml, the training audio), so an upgrade or a changed config builds new entries
beside the old ones, and the old ones are never read again. ``nsa cache list`` says what each
entry is and whether this nsa's defaults use it; ``nsa cache prune`` removes the others.

Which entries the defaults use is decided by the product's own path functions (the same names a
default replay, live, synth or demo opens), never by building anything:

- the default corpora (``default_corpus_path``) and banks (``default_bank_folder``: keyed by the
  corpus's manifest and record, config/model.toml and the training record);
- what is derived from a default bank (its classifier, the live speech prefix gate and the
  background gate when config/live.toml turns them on, its world-adapted bank): keyed by the bank's training audio, which
  only the bank file holds, so the bank is read (0.3 s for the default bank here; nothing is
  trained, no classifier or clip file is opened);
- the retarget fit of the default rig (its path comes from ``sim.rig``, passed in by the CLI);
- the featurised clip caches (voice world, generated non-target sounds): read only while a
  derived default is being built, so they count as used while one of those is missing; the
  background gate's own (room backgrounds, mixed targets, its shared features file) only while a
  default background gate is missing.

What cannot be judged is kept: while a default bank is not built (a first run, or an upgrade
whose new bank is not trained yet), nothing derived from a bank is removed. ``--model BANK`` adds
what replay/live with that bank would open (its default classifier).

Prune removes nothing while any build holds its lock (``nsa.paths.build_lock``, tried without
waiting: a build reads entries it holds no lock on, as a classifier's build reads the clip caches;
each entry's own lock is taken again while it is removed) and never leaves half an entry: it is first
renamed to a hidden ``.NAME.pruning-PID`` name (atomic), then deleted; debris of an interrupted
prune, or of a build whose process is gone, is removed by the next prune.
"""

from __future__ import annotations

import errno
import os
import re
import shutil
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

try:
    import fcntl
except ImportError:  # Windows: no advisory locks; prune cannot see builds under way there
    fcntl = None  # type: ignore[assignment]

# The names nsa gives cache entries (the path functions in the module docstring): (pattern, kind,
# what the entry is for). Every name nsa writes into the cache is one of these
# (tests/nsa/test_cache_cmd.py reads the source for them); any other name is not nsa's: it is
# listed as "unknown" and left alone.
_CLIPS = r"-[0-9a-f]{16}\.npz"  # ``nsa.hmm.bank_classifier.clips_path``: NAME-<hash>.npz
_KINDS: tuple[tuple[re.Pattern[str], str, str], ...] = tuple((re.compile(p), k, w) for p, k, w in (
    (r"corpus-v\d+-p\d+-t\d+-s\d+(-[a-z]+)*", "corpus",
     "a synthetic performer corpus (audio + facial motion) a bank is trained on"),
    (r"bank-classifier-[0-9a-f]{16}\.npz", "classifier",
     "a bank's action classifier (laugh/cry/sneeze/yawn/other), trained on the synthetic voice world"),
    (r"bank-world-[0-9a-f]{16}\.npz", "world-bank", "a bank's audio side adapted to the voice world's speakers"),
    (r"speech-prefix-gate-[0-9a-f]{16}\.npz", "prefix-gate",
     "a bank's live speech prefix gate (config/live.toml [select] speech_prefix_gate)"),
    (r"background-gate-[0-9a-f]{16}\.npz", "background-gate",
     "a bank's background gate: room noise, hum or babble comes out 'other', not animated "
     "(config/live.toml [select] background_gate)"),
    (r"background-gate-features-[0-9a-f]{16}\.npz", "gate-features",
     "the background gate's event features, shared by every bank's gate (a further bank's gate builds in seconds)"),
    (r"bank-[a-z-]+-K\d+-[0-9a-f]{12}", "bank", "a model bank: the audio-visual HMMs replay, live, synth and demo use"),
    (r"voice-world" + _CLIPS, "clips", "featurised voice-world takes: what the classifiers and gates learn actions from"),
    (r"voice-world-crops" + _CLIPS, "clips", "featurised cuts of voice-world takes (classifier training)"),
    (r"generated-other" + _CLIPS, "clips", "featurised generated non-target sounds: the classifier's 'other'"),
    (r"nontarget" + _CLIPS, "clips", "featurised voice-world coughs and sighs: the cough-and-sigh gate's negatives"),
    (r"backgrounds" + _CLIPS, "clips", "featurised generated room backgrounds: the background gate's negatives"),
    (r"background-mixed-targets" + _CLIPS, "clips",
     "featurised voice-world actions in a room background: the background gate's positives"),
    (r"retarget_[0-9a-f]{16}\.npz", "retarget", "a rig's fitted retarget map (face markers to servo angles)")))
# The clip caches only a background gate's build reads (the classifier's build reads the others).
_GATE_CLIPS = re.compile(r"(backgrounds|background-mixed-targets)" + _CLIPS)
_WHAT = {"lock": "a build lock (.NAME.lock) whose entry is gone",
         "debris": "what a build or a prune left behind (a hidden temporary name)",
         "unknown": "not a name nsa makes"}
# Hidden names a build or a prune leaves while it runs: corpus builds (nsa.corpus.make), atomic
# writes (nsa.io.atomic: ``.NAME.<random><suffix>``), this module's own renames.
_BUILDING = re.compile(r"^\.(?P<name>.+)\.building-(?P<pid>\d+)-\d+$")
_PRUNING = re.compile(r"^\.(?P<name>.+)\.pruning-(?P<pid>\d+)$")
_LOCK = re.compile(r"^\.(?P<name>.+)\.lock$")
# This nsa's own copy of an entry a newer nsa made (``nsa.paths.own_copy``): ``NAME.nsa-X.Y.Z.npz``.
_OWN_COPY = re.compile(r"^(?P<stem>.+)\.nsa-(?P<version>\d+\.\d+\.\d+)(?P<suffix>\.npz)?$")
_TEMP = re.compile(r"^\.(?P<name>.+)\.[a-z0-9_]{8}(\.[a-z0-9]+)?$")  # tempfile.mkstemp's 8 random characters
# An atomic write's temp file is written in one go (seconds); one untouched this long is a dead
# process's, not a write under way.
STALE_TEMP_S = 3600.0

DEFAULT, UNUSED, UNKNOWN, DEBRIS = "default", "unused", "unknown", "debris"


@dataclass(frozen=True)
class Entry:
    """One cached entry: ``status`` DEFAULT (this nsa's defaults open it), UNUSED (nothing a
    default opens; prune removes it), UNKNOWN (cannot be judged yet: kept) or DEBRIS (what a dead
    build or prune left: removed)."""

    name: str
    kind: str
    bytes: int
    last_used: float  # unix time: the newest of the entry's and its build lock's modification time
    status: str
    why: str

    @property
    def what(self) -> str:
        """What an entry of its name is for (``what_of``)."""
        return what_of(self.name, self.kind)

    def record(self) -> dict[str, object]:
        return {"name": self.name, "kind": self.kind, "bytes": self.bytes,
                "last_used_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(self.last_used)),
                "status": self.status, "why": self.why, "what": self.what}


@dataclass
class DefaultUses:
    """The entry names this nsa's defaults open (name -> what for), and why derived entries or
    clip caches cannot be judged (None: they can)."""

    names: dict[str, str] = field(default_factory=dict)
    derived_unknown: str | None = None  # a default bank is not built: its derived files' names are unknown
    clips_needed: str | None = None  # a derived default is missing: building it reads the clip caches
    gate_clips_needed: str | None = None  # a default background gate is missing: its build reads its clips


def default_uses(models: Iterable[str | Path] = (), retarget: Path | None = None,
                 prefix_gate: bool = False, background_gate: bool = False) -> DefaultUses:
    """What the default banks (markers always; the blendshape bank once its corpus exists) and
    ``models`` open in ``nsa.paths.cache_dir()`` (module docstring). ``retarget``: the default
    rig's fit (``sim.rig.default_retarget_path``); ``prefix_gate`` / ``background_gate``:
    config/live.toml's ``[select] speech_prefix_gate`` / ``background_gate``, which make that gate
    of a bank a default."""
    from nsa.corpus.default import default_corpus_path
    from nsa.errors import NewerFileError
    from nsa.hmm.bank import Bank
    from nsa.hmm.bank_classifier import classifier_path, prefix_gate_path
    from nsa.paths import own_copy
    from nsa.hmm.train import BANK_FILE, DEFAULT_MODELS, default_bank_folder, is_default_model
    from nsa.hmm.world_bank import world_bank_path

    uses = DefaultUses()
    derived: list[Path] = []
    gates: list[Path] = []

    def add_gate(bank: Bank, what: str) -> None:  # as default_background_gate: none for a bank it skips
        from nsa.hmm.bank_classifier import adaptation_clips, background_gate_path, bank_actions

        if background_gate and not adaptation_clips(bank)[0] and len(bank_actions(bank)) >= 2:
            uses.names.setdefault(background_gate_path(bank).name, f"{what}'s background gate")
            gates.append(background_gate_path(bank))

    for model, motion in DEFAULT_MODELS.items():
        corpus = default_corpus_path(motion=motion)
        if motion != "markers" and not corpus.is_dir():
            continue  # never asked for (`--model default-tracks` builds it on first use)
        uses.names.setdefault(corpus.name, f"the {model!r} bank's corpus")
        if not (corpus / "manifest.csv").is_file() or not (corpus / "corpus.json").is_file():
            uses.derived_unknown = f"the {model!r} bank's corpus is not built"
            continue
        folder = default_bank_folder(corpus, motion=motion)
        uses.names[folder.name] = f"the {model!r} bank"
        if not (folder / BANK_FILE).is_file():
            uses.derived_unknown = f"the {model!r} bank is not built"
            continue
        try:
            bank = Bank.load(folder)
        except NewerFileError:  # a newer nsa's bank: this nsa's defaults derive from its own copy beside it
            mine = own_copy(folder / BANK_FILE)
            if not mine.is_file():
                uses.derived_unknown = f"the {model!r} bank in the cache is a newer nsa's; this nsa's is not built"
                continue
            uses.names[folder.name] = f"the {model!r} bank (a newer nsa's, and this nsa's own copy {mine.name})"
            bank = Bank.load(mine)
        derived += [classifier_path(bank), world_bank_path(bank)] + ([prefix_gate_path(bank)] if prefix_gate else [])
        uses.names.setdefault(classifier_path(bank).name, f"the {model!r} bank's default classifier")
        uses.names[world_bank_path(bank).name] = f"the {model!r} bank adapted to the voice world"
        if prefix_gate:
            uses.names[prefix_gate_path(bank).name] = f"the {model!r} bank's live speech prefix gate"
        add_gate(bank, f"the {model!r} bank")
    for model in models:
        if is_default_model(model):
            continue  # named above
        bank = Bank.load(model)
        uses.names.setdefault(classifier_path(bank).name, f"{model}'s default classifier")
        derived.append(classifier_path(bank))
        if prefix_gate:
            uses.names[prefix_gate_path(bank).name] = f"{model}'s live speech prefix gate"
            derived.append(prefix_gate_path(bank))
        add_gate(bank, str(model))
    if retarget is not None:
        uses.names[retarget.name] = "the default rig's retarget fit"
    missing = [p.name for p in derived + gates if not p.exists()]
    missing_gates = [p.name for p in gates if not p.exists()]
    if uses.derived_unknown:
        uses.clips_needed = uses.derived_unknown
        uses.gate_clips_needed = uses.derived_unknown if background_gate else None
    elif missing:
        uses.clips_needed = f"building {missing[0]} reads them"
        uses.gate_clips_needed = f"building {missing_gates[0]} reads them" if missing_gates else None
    return uses


def kind_of(name: str) -> str:
    """The kind of a cache entry's name (``_KINDS``; "unknown" for a name nsa does not make)."""
    return next((kind for pattern, kind, _ in _KINDS if pattern.fullmatch(name)), "unknown")


def what_of(name: str, kind: str | None = None) -> str:
    """What an entry of this name is for (``_KINDS``; for a lock, debris or a stranger, ``_WHAT``).
    An own copy (``nsa.paths.own_copy``) is what the entry it stands beside is."""
    base = _base_name(name)
    found = next((what for pattern, _, what in _KINDS if pattern.fullmatch(base)), None)
    return found or _WHAT.get(kind or "unknown", _WHAT["unknown"])


def _base_name(name: str) -> str:
    """The entry name an own copy (``NAME.nsa-X.Y.Z.npz``) stands beside; any other name itself."""
    own = _OWN_COPY.match(name)
    return f"{own['stem']}{own['suffix'] or ''}" if own else name


def _size(path: Path) -> int:
    try:
        if path.is_dir() and not path.is_symlink():
            return sum(p.lstat().st_size for p in path.rglob("*") if not p.is_dir())
        return path.lstat().st_size
    except OSError:  # removed while we looked (another prune)
        return 0


def _mtime(path: Path) -> float:
    try:
        return path.lstat().st_mtime
    except OSError:
        return 0.0


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def _debris_status(name: str, path: Path, now: float) -> tuple[str, str] | None:
    """(status, why) of a hidden build/prune leftover; None for a hidden name that is none."""
    m = _BUILDING.match(name) or _PRUNING.match(name)
    if m:
        pid = int(m["pid"])
        if pid != os.getpid() and _alive(pid):
            return UNKNOWN, f"process {pid} is building or removing {m['name']}"
        return DEBRIS, f"left by process {pid}, which is gone"
    if _LOCK.match(name):
        return None
    temp = _TEMP.match(name)
    if temp and kind_of(_base_name(temp["name"])) != "unknown":  # an atomic write's temp file
        if now - _mtime(path) < STALE_TEMP_S:
            return UNKNOWN, "a write under way (or less than an hour old)"
        return DEBRIS, "a write that never finished (untouched for an hour)"
    return None


def scan(root: Path, uses: DefaultUses, now: float | None = None) -> list[Entry]:
    """Every entry of the cache folder ``root``, judged against ``uses``; sorted by name. Lock
    files are not entries: their time is their entry's last use, and one whose entry is gone is
    an entry of kind "lock". A name nsa does not make, hidden or not, is an entry of kind
    "unknown" (kept): nothing in the folder goes unlisted but the locks of listed entries."""
    now = time.time() if now is None else now
    names = sorted(os.listdir(root)) if root.is_dir() else []
    present = set(names)
    out = []
    for name in names:
        path = root / name
        if name.startswith("."):
            lock = _LOCK.match(name)
            if lock and lock["name"] not in present:
                status = DEFAULT if lock["name"] in uses.names else UNUSED
                out.append(Entry(name, "lock", _size(path), _mtime(path), status,
                                 "the build lock of a default not built yet" if status == DEFAULT
                                 else f"the build lock of {lock['name']}, which is gone"))
                continue
            judged = _debris_status(name, path, now)
            if judged:
                out.append(Entry(name, "debris", _size(path), _mtime(path), *judged))
            elif not lock:  # not nsa's: shown, never removed
                out.append(Entry(name, "unknown", _size(path), _mtime(path), UNKNOWN,
                                 "not a name nsa makes: left alone"))
            continue
        own = _OWN_COPY.match(name)
        base = f"{own['stem']}{own['suffix'] or ''}" if own else name
        kind = kind_of(base)
        last = max(_mtime(path), _mtime(root / f".{name}.lock"))
        if base in uses.names:
            status, why = DEFAULT, uses.names[base]
        elif kind == "unknown":
            status, why = UNKNOWN, "not a name nsa makes: left alone"
        elif (kind == "gate-features" or _GATE_CLIPS.fullmatch(base)) and uses.gate_clips_needed:
            status, why = DEFAULT, f"what a default background gate's build reads ({uses.gate_clips_needed})"
        elif kind == "clips" and not _GATE_CLIPS.fullmatch(base) and uses.clips_needed:
            status, why = DEFAULT, f"featurised clips a default's build may read ({uses.clips_needed})"
        elif kind in ("classifier", "world-bank", "prefix-gate", "background-gate") and uses.derived_unknown:
            status, why = UNKNOWN, f"cannot tell yet: {uses.derived_unknown} (run `nsa replay` once)"
        else:
            status, why = UNUSED, _unused_why(kind, base)
        if own and kind != "unknown":  # a copy beside a newer nsa's file of that name (nsa.paths.own_copy)
            from nsa import __version__

            if own["version"] == __version__:
                why = f"this nsa's own copy beside {base}, a newer nsa's: {why}"
            else:
                status, why = UNUSED, f"nsa {own['version']}'s own copy beside {base} (not this nsa's)"
        out.append(Entry(name, kind, _size(path), last, status, why))
    return out


def _unused_why(kind: str, name: str) -> str:
    from nsa.corpus.versions import GENERATOR_VERSION

    if kind == "corpus" and name.startswith(f"corpus-v{GENERATOR_VERSION}-"):
        return ("a corpus this nsa builds only for an opt-in or an evaluation (the clean corpus of "
                "--compensate dry, nsa eval; built again on use)")
    return {"corpus": "made by another corpus generator version",
            "bank": "not a default bank of this nsa (another corpus, config, front end or version)",
            "classifier": "no default bank of this nsa (nor a --model bank) uses it",
            "world-bank": "no default bank of this nsa adapts to it",
            "prefix-gate": "no default bank of this nsa uses it (or the prefix gate is off)",
            "background-gate": "no default bank of this nsa uses it (or the background gate is off)",
            "gate-features": "no default background gate is left to build from them (or the gate is off)",
            "clips": ("no default background gate is left to build from them (or the gate is off)"
                      if _GATE_CLIPS.fullmatch(name) else "every default built from them is built"),
            "retarget": "not the default rig's fit (another rig file, model or nsa version)"}.get(kind, "unused")


def builds_under_way(root: Path) -> list[tuple[str, str]]:
    """(entry name, holder's pid as its lock file says) of every build lock held in ``root``: a
    build (or a load under the lock) is running and may read any entry."""
    out = []
    for name in sorted(os.listdir(root)) if root.is_dir() else []:
        lock = _LOCK.match(name)
        if lock:
            with _held(root, lock["name"]) as mine:
                if not mine:
                    try:
                        pid = (root / name).read_text().strip() or "?"
                    except OSError:
                        pid = "?"
                    out.append((lock["name"], pid))
    return out


@contextmanager
def _held(root: Path, name: str) -> Iterator[bool]:
    """Hold ``name``'s build lock (``nsa.paths.build_lock``'s file) without waiting: yields False
    when another process holds it (a build under way). The lock file is not created."""
    lock = root / f".{name}.lock"
    if fcntl is None or not lock.exists():
        yield True
        return
    try:
        f = open(lock, "r+")
    except OSError as e:
        if e.errno in (errno.ENOENT,):
            yield True
            return
        raise
    with f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            yield False
            return
        yield True


@dataclass(frozen=True)
class Pruned:
    """What ``prune`` did with one entry: ``removed`` (or, in a dry run, would remove) or why not."""

    entry: Entry
    removed: bool
    reason: str = ""


def prune(root: Path, entries: Iterable[Entry], dry_run: bool = False) -> list[Pruned]:
    """Remove the UNUSED and DEBRIS ``entries`` of ``root`` (module docstring: nothing while any
    build lock is held, never half an entry); ``dry_run``: only say what would go."""
    out: list[Pruned] = []
    busy = builds_under_way(root)
    if busy:  # a build reads entries it holds no lock on (a classifier's clips): remove nothing
        why = f"a build is under way ({busy[0][0]}, pid {busy[0][1]})"
        return [Pruned(e, False, why) for e in entries if e.status in (UNUSED, DEBRIS)]
    for e in entries:
        if e.status not in (UNUSED, DEBRIS):
            continue
        base = _LOCK.match(e.name)["name"] if e.kind == "lock" else e.name  # type: ignore[index]
        with _held(root, base) as mine:
            if not mine:
                out.append(Pruned(e, False, "a build holds its lock"))
                continue
            if dry_run:
                out.append(Pruned(e, True))
                continue
            _remove(root / e.name)
            if e.kind not in ("lock", "debris"):
                # the lock goes with its entry, while held: a process that opened it before and waits
                # on it would then build into a fresh name beside a second builder; both write whole
                # files by rename, so the worst is the work done twice, never a torn entry
                (root / f".{base}.lock").unlink(missing_ok=True)
        out.append(Pruned(e, True))
    return out


def _remove(path: Path) -> None:
    """Delete ``path`` so that no reader ever finds half of it under its name: a file is unlinked
    (atomic); a folder is renamed to ``.NAME.pruning-PID`` first, then deleted."""
    if not path.is_dir() or path.is_symlink():
        path.unlink(missing_ok=True)
        return
    if _PRUNING.match(path.name) or _BUILDING.match(path.name):
        shutil.rmtree(path)
        return
    hidden = path.with_name(f".{path.name}.pruning-{os.getpid()}")
    os.replace(path, hidden)
    shutil.rmtree(hidden)
