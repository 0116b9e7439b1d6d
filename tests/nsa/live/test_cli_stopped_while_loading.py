"""`nsa replay/live --json` stopped by a signal while the models load (minutes on a first run: the
default classifier trains) print one JSON document saying so (docs/JSON.md, "A run stopped before
its document"): before, stdout was empty and a program driving nsa could not tell "killed while
loading" from a crash that printed nothing. A real child process, a real signal, an empty cache
(so the classifier must train: the signal lands while it does, every time)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from nsa import __version__
from nsa.io.audio import save_audio
from tests.nsa.live.test_json_docs import _section

TRAINING = "training the default action classifier"  # nsa.hmm.bank_classifier's first line


def _stopped_while_loading(argv: list[str], sig: signal.Signals, cache: Path) -> tuple[int, str, str]:
    env = {**os.environ, "NSA_CACHE": str(cache)}  # empty: the classifier is trained, not loaded
    proc = subprocess.Popen([sys.executable, "-m", "nsa.cli", *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    try:
        said: list[str] = []
        deadline = time.monotonic() + 120
        while not said or TRAINING not in said[-1]:
            said.append(proc.stderr.readline())
            if (not said[-1] and proc.poll() is not None) or time.monotonic() > deadline:
                break
        assert TRAINING in said[-1], f"never reached the classifier's training (exit {proc.poll()}): " \
            + "".join(said)[-2000:]
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return proc.returncode, out, "".join(said) + err


@pytest.fixture(scope="module")
def clip(corpus_clips, tmp_path_factory) -> Path:
    return save_audio(tmp_path_factory.mktemp("stopped") / "laugh.wav", corpus_clips["laugh"][: 48000], 48000)


@pytest.mark.parametrize("command, sig", [("replay", signal.SIGTERM), ("live", signal.SIGINT),
                                          ("replay", signal.SIGHUP)])
def test_a_run_stopped_while_the_models_load_says_so_in_its_document(command, sig, clip, tiny_bank_dir,
                                                                     tmp_path) -> None:
    argv = ([command, str(clip), "--out", str(tmp_path / "out"), "--fast"] if command == "replay"
            else [command, "--input-file", str(clip)])
    code, out, err = _stopped_while_loading(
        [*argv, "--backend", "mock", "--model", str(tiny_bank_dir), "--no-profile", "--json"], sig,
        tmp_path / "cache")
    assert code == 128 + sig, err[-2000:]
    assert "Traceback" not in err, err[-2000:]
    doc = json.loads(out)  # one document, the whole of stdout
    assert set(doc) == set(_section("A run stopped before its document")), "docs/JSON.md names other keys"
    assert doc == {"stopped": "signal", "signal": sig.name, "stop_reason": "interrupted", "command": command,
                   "stage": "loading the models", "completed": ["checking the inputs"],
                   "nsa_version": __version__}, out
    # nothing half-built is left to be served as the classifier next time
    assert not list((tmp_path / "cache").glob("bank-classifier-*.npz"))


def test_without_json_a_stopped_load_prints_nothing_on_stdout(clip, tiny_bank_dir, tmp_path) -> None:
    code, out, err = _stopped_while_loading(
        ["replay", str(clip), "--out", str(tmp_path / "out"), "--fast", "--backend", "mock",
         "--model", str(tiny_bank_dir), "--no-profile"], signal.SIGTERM, tmp_path / "cache")
    assert code == 143, err[-2000:]
    assert out == "" and "nsa: interrupted" in err, (out, err[-2000:])
