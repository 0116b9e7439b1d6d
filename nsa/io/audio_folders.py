"""A user's folder of recordings as nsa's folder commands read it: which files are clips, and
which sub-folder names are the action labels.

A user's own folder holds more than clips (a ``notes.txt``, a Finder's ``.DS_Store``, the
``._take.wav`` metadata twin macOS writes beside every file it copies to a USB stick) and label
folders named as a person names them (``Laugh/``, ``yawns/``, ``crying/``). Before this module a
file of another suffix vanished without a word (``nsa adapt`` counted fewer clips), a ``._`` twin
stopped the run as an unreadable WAV, and ``yawns/`` was skipped as a sound that is none of the
actions: the adapted bank then lacked the user's yawns and nothing said why.
"""

from __future__ import annotations

import difflib
import logging
from pathlib import Path

from nsa.io.audio import READ_SUFFIXES
from nsa.markers import ACTIONS

log = logging.getLogger(__name__)

# How people name a folder of one action: the plural, the -ing and past forms, the noun.
ACTION_FORMS = {
    "laugh": ("laughs", "laughing", "laughed", "laughter"),
    "cry": ("cries", "crying", "cried", "crys"),
    "sneeze": ("sneezes", "sneezing", "sneezed"),
    "yawn": ("yawns", "yawning", "yawned"),
}
# A one-letter slip in a five- or six-letter label (sneze, laugth, lauhg) is above this
# difflib ratio; the sounds users keep beside them (cough 0.6 to laugh, snore 0.55 to sneeze,
# dawn and yarn 0.75 to yawn) are below it.
TYPO_RATIO = 0.8


def is_hidden(path: Path) -> bool:
    """A file a user does not see and did not record: ``.DS_Store``, macOS's ``._take.wav``."""
    return path.name.startswith(".")


def audio_files(folder: Path) -> list[Path]:
    """The clips of ``folder`` (not its sub-folders), sorted: the files whose suffix
    ``nsa.io.audio.load_audio`` reads (``READ_SUFFIXES``, any case), hidden files left out. The
    other files are named in one warning, so a clip in a format nsa does not read is never
    silently missing from the count."""
    clips, other = [], []
    for p in sorted(folder.iterdir()):
        if p.is_dir() or is_hidden(p):
            continue
        (clips if p.suffix.lower() in READ_SUFFIXES else other).append(p)
    if other:
        log.warning("%s: skipping %d file(s) that are not audio nsa reads (%s): %s", folder, len(other),
                    " ".join(READ_SUFFIXES), ", ".join(p.name for p in other[:5]) + (" ..." if len(other) > 5 else ""))
    return clips


def label_near_miss(name: str) -> str | None:
    """The action a folder called ``name`` was surely meant to hold when it is not exactly that
    label: another case (``Laugh``), an inflection (``yawns``, ``crying``: ``ACTION_FORMS``) or a
    one-letter slip (``sneze``); None for an exact label and for a name that is none (``cough``,
    ``other``), which the commands treat as a non-target sound."""
    if name in ACTIONS:
        return None
    low = name.strip().lower()
    for action in ACTIONS:
        if low == action or low in ACTION_FORMS.get(action, ()):
            return action
    close = difflib.get_close_matches(low, ACTIONS, n=1, cutoff=TYPO_RATIO)
    return close[0] if close else None


def near_miss_message(name: str, action: str) -> str:
    """The one line that tells a user how to name the folder ``name`` that looks like ``action``."""
    return (f"folder {name}/ looks like the label {action}/ but is not one: rename it {action}/ (the labels "
            f"are the folder names {', '.join(f'{a}/' for a in ACTIONS)}, lower-case; sounds that are none "
            "of them go in other/)")
