"""`nsa corpus make` and `nsa corpus show` through the real entry point."""

from __future__ import annotations

import json

from nsa.cli import main


def test_corpus_make_and_show(tmp_path, capsys) -> None:
    out = tmp_path / "c"
    assert main(["-q", "corpus", "make", str(out), "--performers", "1", "--takes", "1", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["takes"] == 4 and summary["performers"] == ["P01"]
    png = tmp_path / "take.png"
    assert main(["-q", "corpus", "show", str(out / "P01_laugh_01"), "-o", str(png), "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["take"] == "P01_laugh_01" and shown["pca_components"] >= 1
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_take_is_one_line_error(tmp_path, capsys) -> None:
    assert main(["corpus", "show", str(tmp_path / "nope"), "-o", str(tmp_path / "x.png")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("nsa: error:") and "not a take" in err and "\n" not in err
    assert not (tmp_path / "x.png").exists()
