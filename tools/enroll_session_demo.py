"""The microphone session of ``nsa enroll`` with file-backed takes, for a terminal capture on a
machine without an audio input (docs/enroll.md): the same prompts, meter, per-take lines and
keys as ``nsa enroll --device N``; the microphone is replaced by real-time playback of a
synthetic performer's takes (``tools.enroll_results.synthetic_voice``, P10 of seed 101).

Run in a terminal: ``.venv/bin/python tools/enroll_session_demo.py BANK OUT_PROFILE``.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def main(argv: list[str]) -> int:
    from nsa.app.enroll import FileFeed, Session, make_profile, report_lines, session_prompts, terminal_ask
    from nsa.hmm.bank import Bank
    from nsa.live.config import LiveConfig
    from nsa.markers import ACTIONS
    from tools.enroll_results import synthetic_voice

    bank, out = Bank.load(argv[0]), Path(argv[1])
    takes = Path(tempfile.mkdtemp(prefix="nsa-session-")) / "takes"
    synthetic_voice(takes, 9, 101, range(4))
    clips = {k: sorted((takes / k).glob("*.wav")) for k in (*ACTIONS, "room", "speech")}
    detect = dict(LiveConfig.load().detect)
    session = Session(bank, detect, ask=terminal_ask(sys.stdin), live_meter=sys.stdout.isatty())
    session.run(FileFeed(clips, bank.sr, realtime=True), session_prompts(3))
    profile = make_profile(session.results, bank, out, name="alex", base_detect=detect).profile
    print("\n".join(report_lines(profile)))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
