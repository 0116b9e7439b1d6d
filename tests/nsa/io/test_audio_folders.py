"""A user's folder of recordings as the folder commands read it (nsa.io.audio_folders): label folders
named nearly right are refused naming the folder, hidden files are no clips. `nsa adapt`'s side is in
tests/nsa/hmm/test_adapt.py; here `nsa enroll --from`'s, which enrolled a `yawns/` folder as `other`
(the profile then learnt to reject the user's yawns, and its advice said "yawn: no takes")."""

from __future__ import annotations

import numpy as np
import pytest
import soundfile as sf

from nsa.app.enroll import folder_prompts
from nsa.errors import InputError
from nsa.io.audio_folders import label_near_miss


@pytest.mark.parametrize("name,meant", [("Laugh", "laugh"), ("LAUGHS", "laugh"), ("laughter", "laugh"),
                                        ("cries", "cry"), ("Crying", "cry"), ("sneezing", "sneeze"),
                                        ("sneze", "sneeze"), ("yawns", "yawn"), ("Yawning", "yawn"),
                                        ("laugth", "laugh"), (" yawn ", "yawn")])
def test_near_misses_name_the_label_meant(name: str, meant: str) -> None:
    assert label_near_miss(name) == meant


def _clip(path, rng) -> None:
    x = rng.normal(0, 0.001, 24000)
    x[8000:16000] += rng.normal(0, 0.1, 8000)
    sf.write(path, x.astype(np.float32), 48000)


def test_enroll_from_a_folder_refuses_a_label_folder_named_nearly_right(tmp_path) -> None:
    rng = np.random.default_rng(11)
    print("[seed] 11")
    for label in ("laugh", "other", "yawns"):
        (tmp_path / label).mkdir()
        _clip(tmp_path / label / "a.wav", rng)
    with pytest.raises(InputError) as e:
        folder_prompts(tmp_path)
    msg = str(e.value)
    assert len(msg.splitlines()) == 1 and str(tmp_path / "yawns") in msg and "rename it yawn/" in msg, msg
    (tmp_path / "yawns").rename(tmp_path / "yawn")
    (tmp_path / "yawn" / "._a.wav").write_bytes(b"\x00\x05\x16\x07" + bytes(4092))  # macOS's metadata twin
    clips, prompts = folder_prompts(tmp_path)
    assert {k: [p.name for p in v] for k, v in clips.items()} == {"laugh": ["a.wav"], "other": ["a.wav"],
                                                                  "yawn": ["a.wav"]}
    assert sorted((p.label, p.kind) for p in prompts) == [("laugh", "laugh"), ("other", "other"), ("yawn", "yawn")]
