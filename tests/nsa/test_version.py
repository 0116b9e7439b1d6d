"""nsa's version lives in one place (nsa/__init__.py) and names the session that made the
release, so a program reading a document's `nsa_version` can tell which keys it may hold."""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path

import nsa

ROOT = Path(__file__).resolve().parents[2]


def _minor() -> int:
    m = re.fullmatch(r"0\.(\d+)\.(\d+)", nsa.__version__)
    assert m, f"nsa.__version__ {nsa.__version__!r} is not 0.<session>.<patch>"
    return int(m.group(1))


def test_pyproject_reads_the_version_from_the_package() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "version" not in project["project"], "a second copy of the version in pyproject.toml"
    assert "version" in project["project"]["dynamic"]
    assert project["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "nsa.__version__"}


def test_every_since_session_in_the_docs_is_covered_by_the_version() -> None:
    """A key documented as added in session N needs nsa_version >= 0.N: a session that adds one
    and leaves the version behind fails here (docs/JSON.md, "Which nsa wrote a document")."""
    sessions = [int(n) for doc in ("docs/JSON.md", "docs/enroll.md")
                for n in re.findall(r"since session (\d+)", (ROOT / doc).read_text())]
    assert 29 in sessions, "docs/JSON.md no longer says when nsa_version came"
    assert max(sessions) <= _minor(), (max(sessions), nsa.__version__)


def test_eval_results_and_a_live_recording_say_which_nsa_wrote_them(tmp_path) -> None:
    import numpy as np

    from nsa.live.records import Recording
    from nsa.research.report import write_real_audio, write_results, write_select_plus

    write_results({"summary": {}}, tmp_path / "eval.json", command="nsa eval x")
    write_real_audio({"clips": 0}, tmp_path / "real.json")
    write_select_plus([], "data", tmp_path / "plus.json")
    for name in ("eval.json", "real.json", "plus.json"):
        assert json.loads((tmp_path / name).read_text())["nsa_version"] == nsa.__version__, name
    rec = Recording(("jaw",), 16000, 60.0)
    rec.add_audio(np.zeros(160, np.float32))
    rec.save(tmp_path / "rec", [], {})
    assert json.loads((tmp_path / "rec" / "session.json").read_text())["nsa_version"] == nsa.__version__
