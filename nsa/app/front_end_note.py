"""One line when a user's bank computes its audio features with other settings than this nsa's
default (config/model.toml ``[features]``).

Such a file keeps running on its own recorded front end (an upgrade never breaks it: the bank,
its classifier and its profile all compute what it was trained on), so nothing else would tell its
user that the default moved on and that a retrain (an adapted bank: retrain, then adapt again)
brings it there. Said where a user's bank is loaded for replay, live, synth and adapt; never for
the default banks, which are rebuilt on the default.
"""

from __future__ import annotations

import logging
from dataclasses import asdict
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)


def front_end_note(bank: Any, path: str | Path) -> str | None:
    """The line for ``bank`` (loaded from ``path``), or None when its front end is the default's."""
    from nsa.hmm.takes import features_config

    mine, default = asdict(bank.features), asdict(features_config())
    diff = [f"{k} {mine[k]!r}, the default {default[k]!r}" for k in sorted(mine) if mine[k] != default.get(k)]
    if not diff:
        return None
    again = ", then nsa adapt it again" if getattr(bank, "adaptation", None) is not None else ""
    return (f"{path}: computes its audio features with other settings than this nsa's default "
            f"({'; '.join(diff)}): it runs as trained; to use the default, retrain it "
            f"(nsa train DATA -o FILE{again})")


def say_front_end(bank: Any, path: str | Path) -> None:
    """Log ``front_end_note`` (INFO: shown unless -q) when there is one."""
    note = front_end_note(bank, path)
    if note:
        log.info("%s", note)
