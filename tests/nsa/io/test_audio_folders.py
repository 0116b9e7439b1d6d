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


def _folders(root, labels, seed: int) -> None:
    """One clip in a folder per label (a user's labelled folder), seeded and printed."""
    rng = np.random.default_rng(seed)
    print(f"[seed] {seed}")
    for label in labels:
        (root / label).mkdir()
        _clip(root / label / "a.wav", rng)


def _rename_with_mac_twin(root, wrong: str, right: str) -> None:
    """The user renames the folder the error named; macOS leaves a metadata twin of its clip."""
    (root / wrong).rename(root / right)
    (root / right / "._a.wav").write_bytes(b"\x00\x05\x16\x07" + bytes(4092))


def _refuses_the_near_miss(read, folder) -> None:
    """``read(folder.parent)`` refuses in one line that names the folder and the right name."""
    with pytest.raises(InputError) as e:
        read(folder.parent)
    msg = str(e.value)
    assert len(msg.splitlines()) == 1 and str(folder) in msg and "rename it yawn/" in msg, msg


def test_enroll_from_a_folder_refuses_a_label_folder_named_nearly_right(tmp_path) -> None:
    _folders(tmp_path, ("laugh", "other", "yawns"), 11)
    _refuses_the_near_miss(folder_prompts, tmp_path / "yawns")
    _rename_with_mac_twin(tmp_path, "yawns", "yawn")
    clips, prompts = folder_prompts(tmp_path)
    assert {k: [p.name for p in v] for k, v in clips.items()} == {"laugh": ["a.wav"], "other": ["a.wav"],
                                                                  "yawn": ["a.wav"]}
    assert sorted((p.label, p.kind) for p in prompts) == [("laugh", "laugh"), ("other", "other"), ("yawn", "yawn")]


def test_detect_train_refuses_a_label_folder_named_nearly_right(tmp_path) -> None:
    """`nsa detect train DIR` read `yawns/` as a non-target sound (components `other:yawns`): the
    classifier learnt to reject the user's yawns."""
    from nsa.classify import scan_folder

    _folders(tmp_path, ("laugh", "cough", "Yawns"), 12)
    _refuses_the_near_miss(scan_folder, tmp_path / "Yawns")
    _rename_with_mac_twin(tmp_path, "Yawns", "yawn")
    clips = scan_folder(tmp_path)
    assert sorted((c.path.parent.name, c.path.name, c.label) for c in clips) == [
        ("cough", "a.wav", "other"), ("laugh", "a.wav", "laugh"), ("yawn", "a.wav", "yawn")]


def test_an_other_folder_inside_the_labelled_one_is_trained_once(tmp_path, caplog) -> None:
    """`--other DIR/other` (what `nsa adapt`'s warning used to suggest) trained DIR/other's clips twice:
    once as DIR's non-action sub-folder, once as the --other folder."""
    import logging

    from nsa.classify import scan_folder, scan_other_folder, user_other_clips

    rng = np.random.default_rng(13)
    print("[seed] 13")
    for label in ("laugh", "cry", "other"):
        (tmp_path / "mine" / label).mkdir(parents=True)
        for i in range(2):
            _clip(tmp_path / "mine" / label / f"{i}.wav", rng)
    (tmp_path / "tv").mkdir()
    _clip(tmp_path / "tv" / "news.wav", rng)
    (tmp_path / "tv" / "._news.wav").write_bytes(bytes(4096))   # hidden: no clip
    assert [p.name for p in scan_other_folder(tmp_path / "tv")] == ["news.wav"]
    taken = scan_folder(tmp_path / "mine")
    with caplog.at_level(logging.WARNING, logger="nsa.classify"):
        extra = user_other_clips([tmp_path / "mine" / "other", tmp_path / "tv"], taken)
    assert [(c.path.name, c.label) for c in extra] == [("news.wav", "other")]
    said = [r.getMessage() for r in caplog.records]
    assert len(said) == 1 and "2 of its 2 clips are already in the labelled folder" in said[0], said
    all_paths = [c.path.resolve() for c in taken + extra]
    assert len(all_paths) == len(set(all_paths)) == 7


def test_a_clip_too_short_for_the_classifier_says_what_it_needs(tmp_path) -> None:
    from nsa.classify import clip_mfcc

    sf.write(tmp_path / "click.wav", np.full(320, 0.3, np.float32), 16000)
    with pytest.raises(InputError, match=r"click.wav: clip too short: 0.020 s; expected at least 3 motion frames \(0.050 s\)"):
        clip_mfcc(tmp_path / "click.wav")


def test_detect_train_says_which_labels_have_too_few_clips(tmp_path, caplog) -> None:
    """A cry folder of one clip: all a user saw was sklearn's "Only one sample available"."""
    import logging

    from nsa.classify import train_from_folder

    rng = np.random.default_rng(14)
    print("[seed] 14")
    for label, n in (("laugh", 3), ("cry", 1), ("sneeze", 2), ("cough", 3)):
        (tmp_path / label).mkdir()
        for i in range(n):
            _clip(tmp_path / label / f"s{i}_{label}.wav", rng)
    with caplog.at_level(logging.WARNING, logger="nsa.classify"):
        clf, clips = train_from_folder(tmp_path, sr=48000)
    said = [r.getMessage() for r in caplog.records if r.name == "nsa.classify"]
    assert len(said) == 1 and "cry 1 clip, sneeze 2 clips: a label is learnt from 3 clips or more" in said[0], said
    assert len(clips) == 9 and set(clf.classes_) == {"laugh", "cry", "sneeze", "other"}
