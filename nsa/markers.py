"""The canonical 30-marker set shared by the corpus, the rig's sites and every importer."""

from __future__ import annotations

from collections.abc import Sequence

MARKER_NAMES: tuple[str, ...] = (
    "FH_L", "FH_C", "FH_R",
    "NB", "NT",
    "BR_IN_L", "BR_MID_L", "BR_OUT_L", "BR_IN_R", "BR_MID_R", "BR_OUT_R",
    "LID_UP_L", "LID_LO_L", "LID_UP_R", "LID_LO_R",
    "CHK_L", "CHK_R", "NL_L", "NL_R",
    "UL_C", "UL_L", "UL_R", "LL_C", "LL_L", "LL_R", "MC_L", "MC_R",
    "CHIN", "JAW_L", "JAW_R",
)
N_MARKERS = len(MARKER_NAMES)
MARKER_INDEX: dict[str, int] = {name: i for i, name in enumerate(MARKER_NAMES)}

# Markers that move with the skull: the similarity transform is fitted on these only, so that
# expression (a jaw opening) is not folded into head pose (PAPER_NOTES step 1).
RIGID_MARKERS: tuple[str, ...] = ("FH_L", "FH_C", "FH_R", "NB", "NT")

MARKER_GROUPS: dict[str, tuple[str, ...]] = {
    "forehead": ("FH_L", "FH_C", "FH_R"),
    "nose": ("NB", "NT"),
    "brows": ("BR_IN_L", "BR_MID_L", "BR_OUT_L", "BR_IN_R", "BR_MID_R", "BR_OUT_R"),
    "lids": ("LID_UP_L", "LID_LO_L", "LID_UP_R", "LID_LO_R"),
    "cheeks": ("CHK_L", "CHK_R", "NL_L", "NL_R"),
    "mouth": ("UL_C", "UL_L", "UL_R", "LL_C", "LL_L", "LL_R", "MC_L", "MC_R"),
    "jaw": ("CHIN", "JAW_L", "JAW_R"),
}

# The groups that move with expression: all but the skull's (after alignment those move only by
# capture noise). Per-region PCA and GV compensation work on these.
EXPRESSIVE_GROUPS: dict[str, tuple[str, ...]] = {
    g: names for g, names in MARKER_GROUPS.items() if not set(names) <= set(RIGID_MARKERS)}

ACTIONS: tuple[str, ...] = ("laugh", "cry", "sneeze", "yawn")


def indices(names: tuple[str, ...] | list[str]) -> list[int]:
    """Indices of ``names`` in the canonical order; an unknown name is a KeyError that says so."""
    out = []
    for n in names:
        if n not in MARKER_INDEX:
            raise KeyError(f"unknown marker {n!r}; canonical markers are {', '.join(MARKER_NAMES)}")
        out.append(MARKER_INDEX[n])
    return out


def missing_and_extra(have: Sequence[str], want: Sequence[str]) -> tuple[list[str], list[str]]:
    """The names of ``want`` that ``have`` lacks, and those it has beyond them (for the errors that
    refuse a take, data set or retarget of another marker set by name)."""
    return [n for n in want if n not in have], [n for n in have if n not in want]
