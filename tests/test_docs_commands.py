"""The commands the user-facing docs show are commands nsa accepts: README.md and docs/*.md are
read as a user reads them, and every `nsa ...` they show is checked against the real parser
(``nsa.cli.build_parser``), so an option renamed or removed in the code cannot stay in the docs.

Two strengths of check: a full command line in a code block must parse exactly as written; an
inline mention (often a usage sketch such as ``nsa synth MODEL AUDIO [--json]``) must name a
command that exists and only options that command has. The result pages under docs/results are
records of past runs and are not checked."""

from __future__ import annotations

import argparse
import contextlib
import io
import re
import shlex
from pathlib import Path

import pytest

from nsa.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
GLOBAL_FLAGS = ("-q", "--quiet", "-v", "--verbose")


def _code_block_commands(text: str) -> list[str]:
    out = []
    for block in re.findall(r"```[a-z]*\n(.*?)```", text, re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.strip().removeprefix("$ ").strip()
            if line.startswith("nsa "):
                # a shell line: only the nsa part, before a comment, pipe, redirection or &&
                out.append(re.split(r" #| \| | > | 2>| && ", line)[0].strip())
    return out


def _inline_mentions(text: str) -> list[str]:
    return [m.strip() for m in re.findall(r"`(nsa [^`\n]+)`", text)]


def _subparser(parser: argparse.ArgumentParser, words: list[str]) -> argparse.ArgumentParser:
    for word in words:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs or word not in subs[0].choices:
            break
        parser = subs[0].choices[word]
    return parser


def _options_of(parser: argparse.ArgumentParser) -> set[str]:
    return {o for a in parser._actions for o in a.option_strings}


def _cases() -> list[tuple[str, str, str]]:
    cases = []
    for doc in DOCS:
        text = doc.read_text(encoding="utf-8")
        name = doc.relative_to(ROOT).as_posix()
        cases += [(name, "full", c) for c in _code_block_commands(text)]
        cases += [(name, "mention", m) for m in _inline_mentions(text)]
    return cases


CASES = _cases()


def test_the_docs_show_commands() -> None:
    # the reader below must keep finding them: a README rewrite that hid every command from it
    # would otherwise pass every case vacuously
    assert sum(kind == "full" for _, kind, _ in CASES) >= 10
    assert sum(kind == "mention" for _, kind, _ in CASES) >= 50


@pytest.mark.parametrize(("doc", "line"), [(d, c) for d, k, c in CASES if k == "full"])
def test_a_command_line_in_the_docs_parses(doc: str, line: str) -> None:
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            build_parser().parse_args(shlex.split(line)[1:])
    except SystemExit as e:
        assert not e.code, f"{doc}: `{line}` is refused: {err.getvalue().strip().splitlines()[-1]}"


@pytest.mark.parametrize(("doc", "line"), [(d, c) for d, k, c in CASES if k == "mention"])
def test_an_inline_command_names_only_options_it_has(doc: str, line: str) -> None:
    parser = build_parser()
    for part in line.split("&&"):
        part = part.strip()
        if not part.startswith("nsa "):
            continue
        words = [w for w in part.split()[1:] if w not in GLOBAL_FLAGS]
        # "nsa servo scan|ping|reboot --json": each alternative must have the options shown
        at = next((i for i, w in enumerate(words) if "|" in w and not w.startswith("-")), None)
        paths = [words] if at is None else [[*words[:at], alt] for alt in words[at].split("|")]
        for path in paths:
            command = _subparser(parser, path)
            named = bool(path) and not path[0].startswith("-")
            assert not named or command is not parser, f"{doc}: `{line}`: nsa has no command {path[0]}"
            known = _options_of(command) | set(GLOBAL_FLAGS)
            for option in re.findall(r"(?<![\w-])(--[a-z][a-z0-9-]*|-[a-zA-Z])\b", part):
                assert option in known, f"{doc}: `{line}`: {command.prog} has no option {option}"


def test_the_check_catches_a_renamed_option() -> None:
    # the checks themselves: a made-up option and a made-up flag on a real command are refused
    with pytest.raises(AssertionError, match="has no option --no-such-flag"):
        test_an_inline_command_names_only_options_it_has("x.md", "nsa replay AUDIO [--no-such-flag]")
    with pytest.raises(AssertionError, match="is refused"):
        test_a_command_line_in_the_docs_parses("x.md", "nsa replay clip.wav --no-such-flag")
    with pytest.raises(AssertionError, match="has no command frobnicate"):
        test_an_inline_command_names_only_options_it_has("x.md", "nsa frobnicate")
