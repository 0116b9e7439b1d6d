"""Audio from a C3D's analog channels: labs record the voice into the mocap system's analog board,
so the C3D holds it beside the markers. The manifest's ``audio = c3d:CHANNEL`` reads that channel
(``nsa.io.mocap.read_c3d_analog``: ezc3d, ``(raw - OFFSET) * SCALE * GEN_SCALE`` at ANALOG:RATE)
and a take trains from it as from a WAV.

The files are written by ezc3d itself (float data: the C3D's quantisation is float32's)."""

from __future__ import annotations

import struct
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from nsa.dataset import Dataset, load_take, write_manifest
from nsa.errors import InputError
from nsa.io.audio import resample
from nsa.io.mocap import Motion, read_c3d, read_c3d_analog, read_motion

#: float32 data: one rounding to store raw = value / (SCALE * GEN_SCALE), one to hand the samples
#: on as float32 (nsa.io.audio), each within half an ulp.
F32_RTOL = 2 * 2.0 ** -24 + 1e-12


def write_c3d_with_analog(path: Path, motion: Motion, channels: dict[str, np.ndarray], rate: float, *,
                          scale: list[float] | None = None, gen_scale: float = 1.0,
                          units: list[str] | None = None, bits: int | None = None) -> Path:
    """``motion``'s markers and analog ``channels`` (each cut or zero-padded to the frames' span at
    ``rate``) in one C3D, as a mocap system with an analog board writes it."""
    import ezc3d

    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = np.array([float(motion.fps)])
    c["parameters"]["POINT"]["LABELS"]["value"] = tuple(motion.names)
    c.add_parameter("POINT", "UNITS", "mm")
    c["parameters"]["ANALOG"]["RATE"]["value"] = np.array([float(rate)])
    c["parameters"]["ANALOG"]["LABELS"]["value"] = tuple(channels)
    c.add_parameter("ANALOG", "SCALE", scale or [1.0] * len(channels))
    c["parameters"]["ANALOG"]["GEN_SCALE"]["value"] = np.array([gen_scale])
    c.add_parameter("ANALOG", "UNITS", units or ["V"] * len(channels))
    if bits is not None:
        c.add_parameter("ANALOG", "BITS", [bits])
    t, m = motion.points.shape[:2]
    pts = np.ones((4, m, t))
    pts[:3] = np.transpose(motion.points, (2, 1, 0))
    c["data"]["points"] = pts
    n = int(round(t * rate / motion.fps))
    an = np.zeros((1, len(channels), n))
    for k, x in enumerate(channels.values()):
        an[0, k, : min(n, len(x))] = x[:n]
    c["data"]["analogs"] = an
    c.write(str(path))
    return path


def _set_offsets(path: Path, offsets: tuple[int, ...]) -> None:
    """Set ANALOG:OFFSET (INT16 per channel; ezc3d writes zeros and cannot be told otherwise) in the file."""
    b = bytearray(path.read_bytes())
    kind, dims, at = _parameter_at(bytes(b), "ANALOG", "OFFSET")
    assert kind == 2 and int(np.prod(dims)) == len(offsets)
    b[at:at + 2 * len(offsets)] = struct.pack(f"<{len(offsets)}h", *offsets)
    path.write_bytes(bytes(b))


def _parameter_at(b: bytes, group: str, name: str) -> tuple[int, tuple[int, ...], int]:
    """Parameter GROUP:NAME of a C3D's bytes: its type, dimensions and where its data start (the
    parameter section walked as the C3D guide lays it out: name length, group id, name, offset to
    the next entry, then a parameter's type, dimension count, dimensions, data)."""
    pos = (b[0] - 1) * 512 + 4
    groups: dict[int, str] = {}
    found: dict[tuple[int, str], tuple[int, tuple[int, ...], int]] = {}
    while True:
        n, gid = abs(struct.unpack("b", b[pos:pos + 1])[0]), struct.unpack("b", b[pos + 1:pos + 2])[0]
        if n == 0:
            break
        label = b[pos + 2:pos + 2 + n].decode()
        nxt = struct.unpack("<h", b[pos + 2 + n:pos + 4 + n])[0]
        if gid < 0:
            groups[-gid] = label
        else:
            kind, ndims = struct.unpack("b", b[pos + 4 + n:pos + 5 + n])[0], b[pos + 5 + n]
            found[gid, label] = (kind, tuple(b[pos + 6 + n:pos + 6 + n + ndims]), pos + 6 + n + ndims)
        if nxt == 0:
            break
        pos += 2 + n + nxt
    gid = next(k for k, v in groups.items() if v == group)
    return found[gid, name]


def to_integer_c3d(src: Path, dst: Path, point_scale: float) -> Path:
    """ezc3d's float C3D rewritten in the integer format most capture systems write: points as
    16-bit multiples of POINT:SCALE (mm per count), analog as 16-bit ADC counts (the float file's
    raw values, which must be whole counts already)."""
    b = bytearray(src.read_bytes())
    n_points, n_analog = struct.unpack("<HH", b[2:6])  # points; analog samples per frame
    first, last = struct.unpack("<HH", b[6:10])
    start = (struct.unpack("<H", b[16:18])[0] - 1) * 512
    frames, per = last - first + 1, 4 * n_points + n_analog
    data = np.frombuffer(bytes(b[start:start + 4 * per * frames]), "<f4").reshape(frames, per)
    pts = data[:, :4 * n_points].reshape(frames, n_points, 4)
    counts = data[:, 4 * n_points:]
    assert np.array_equal(counts, np.round(counts)) and np.abs(counts).max() < 2 ** 15
    words = np.zeros((frames, n_points, 4))
    words[..., :3] = np.round(pts[..., :3] / point_scale)
    words[..., 3] = np.where(pts[..., 3] < 0, -1, 0)  # the residual word: -1 marks a point not seen
    body = np.concatenate([words.reshape(frames, -1), counts], axis=1).astype("<i2").tobytes()
    b[12:16] = struct.pack("<f", point_scale)  # header: a positive scale means integer data
    at = _parameter_at(bytes(b), "POINT", "SCALE")[2]
    b[at:at + 4] = struct.pack("<f", point_scale)
    dst.write_bytes(bytes(b[:start]) + body + bytes(-len(body) % 512))
    return dst


@pytest.fixture(scope="module")
def voiced(tmp_path_factory, small_corpus) -> Path:
    """A lab's data set: the corpus's takes with the voice in each C3D's analog channel ``Mic``
    (48 kHz, 800 samples per frame), a force-plate channel beside it, and no WAV."""
    from nsa.io.audio import load_audio

    src = Dataset.load(small_corpus)
    dst = tmp_path_factory.mktemp("voiced")
    rows = []
    for r in src.takes[:4]:
        voice = load_audio(r.audio, None).samples.astype(np.float64)
        m = read_motion(r.motion)
        write_c3d_with_analog(dst / f"{r.take_id}.c3d", m, {"Fz1": np.linspace(0, 700, voice.size), "Mic": voice},
                              48000, scale=[0.5, 0.25], gen_scale=2.0, units=["N", "V"])
        rows.append(replace(r, audio=dst / f"{r.take_id}.c3d", motion=dst / f"{r.take_id}.c3d", audio_channel="Mic"))
    write_manifest(dst, rows)
    return dst


def test_the_analog_voice_equals_the_written_one_within_the_c3ds_quantisation(voiced, small_corpus) -> None:
    """Read back through the manifest, each take's audio is the WAV's, sample for sample, and
    the markers are the C3D's."""
    lab, wav = Dataset.load(voiced), Dataset.load(small_corpus)
    assert (voiced / "manifest.csv").read_text().count(",c3d:Mic,") == len(lab.takes)
    for r in lab.takes:
        a, b = load_take(r), load_take(wav.get(r.take_id))
        assert a.n_frames == b.n_frames and a.audio.dtype == np.float32
        np.testing.assert_allclose(a.audio, b.audio, rtol=F32_RTOL, atol=1e-12)
        np.testing.assert_array_equal(a.markers, b.markers)
    ch = read_c3d_analog(lab.takes[0].motion, "mic")  # labels match without case
    assert (ch.name, ch.rate, ch.units, ch.channels) == ("Mic", 48000.0, "V", ("Fz1", "Mic"))
    assert read_c3d(lab.takes[0].motion).names == read_motion(wav.takes[0].motion).names


def test_scale_gen_scale_and_a_signed_offset_are_applied_as_the_c3d_guide_defines(tmp_path, rng) -> None:
    """value = (raw - OFFSET) * SCALE * GEN_SCALE. ezc3d 1.7 subtracts |OFFSET|: for OFFSET -3 it
    is 2 x 3 x SCALE x GEN_SCALE off."""
    import ezc3d

    x = rng.normal(0, 0.1, 4800)
    y = rng.normal(0, 0.1, 4800)
    m = Motion(("A", "B", "C"), rng.normal(size=(60, 3, 3)), 60.0)
    path = write_c3d_with_analog(tmp_path / "t.c3d", m, {"Mic": x, "Aux": y}, 4800.0, scale=[0.5, 2.0], gen_scale=4.0)
    np.testing.assert_allclose(read_c3d_analog(path, "Mic").samples, x, rtol=F32_RTOL, atol=1e-12)
    _set_offsets(path, (100, -3))  # raw counts: Mic 100 above zero, Aux 3 below
    mic, aux = read_c3d_analog(path, "Mic").samples, read_c3d_analog(path, "Aux").samples
    np.testing.assert_allclose(mic, x - 100 * 0.5 * 4.0, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(aux, y + 3 * 2.0 * 4.0, rtol=1e-6, atol=1e-9)
    ez = ezc3d.c3d(str(path))["data"]["analogs"][0, 1]
    np.testing.assert_allclose(ez, y - 3 * 2.0 * 4.0, rtol=1e-6, atol=1e-9)  # what ezc3d alone gives


def test_an_integer_c3d_gives_the_voice_within_half_an_adc_count(tmp_path, rng) -> None:
    """The format Vicon and Qualisys systems write: 16-bit analog counts, a 12-bit ADC's OFFSET of
    2048 counts, SCALE in volts per count. What comes back is the voice to within half a count."""
    step = 10.0 / 2048  # volts per count: a +/-10 V 12-bit board
    voice = 2.0 * np.sin(2 * np.pi * 220 * np.arange(9600) / 9600) + rng.normal(0, 0.05, 9600)  # V
    counts = np.round(voice / step)
    m = Motion(("A", "B", "C"), rng.uniform(-100, 100, size=(60, 3, 3)), 60.0)
    # float raw = value / (SCALE * GEN_SCALE): whole counts, offset by the board's 2048
    floating = write_c3d_with_analog(tmp_path / "f.c3d", m, {"Mic": (counts + 2048) * step}, 9600.0, scale=[step])
    _set_offsets(floating, (2048,))
    path = to_integer_c3d(floating, tmp_path / "i.c3d", point_scale=0.01)
    ch = read_c3d_analog(path, "Mic")
    assert (ch.rate, ch.samples.size) == (9600.0, 9600)
    assert np.max(np.abs(ch.samples - voice)) <= 0.5 * step + 1e-9
    np.testing.assert_allclose(ch.samples, counts * step, rtol=1e-6, atol=1e-9)  # the counts, exactly
    np.testing.assert_allclose(read_c3d(path).points, m.points, atol=0.005 + 1e-6)  # points: half of 0.01 mm


def test_unsigned_16_bit_counts_are_read_as_unsigned(tmp_path) -> None:
    """ANALOG:FORMAT UNSIGNED (offset-binary boards: counts 0..65535 around OFFSET 32768, which the
    INT16 parameter stores as -32768). ezc3d 1.7 reads the counts as signed: 32769 came back as
    -32767."""
    import ezc3d

    counts = (np.arange(9600) % 4096) - 2048 + 32768
    counts = np.where(counts == 32768, 32769, counts)  # the float file's raw must be a valid INT16 too
    step = 5.0 / 32768
    m = Motion(("A", "B", "C"), np.zeros((60, 3, 3)), 60.0)
    bits = np.where(counts >= 32768, counts - 65536, counts)  # the same 16 bits, as INT16
    f = write_c3d_with_analog(tmp_path / "f.c3d", m, {"Mic": bits * step}, 9600.0, scale=[step])
    c = ezc3d.c3d(str(f))
    c["parameters"]["ANALOG"]["FORMAT"]["value"] = ["UNSIGNED"]
    c.write(str(f))
    _set_offsets(f, (-32768,))
    path = to_integer_c3d(f, tmp_path / "i.c3d", point_scale=0.01)
    np.testing.assert_allclose(read_c3d_analog(path, "Mic").samples, (counts - 32768) * step, rtol=1e-6, atol=1e-9)
    assert ezc3d.c3d(str(path))["data"]["analogs"][0, 0, 2049] != (counts[2049] - 32768) * step  # ezc3d alone


def test_an_analog_rate_other_than_the_models_is_resampled(tmp_path, rng) -> None:
    from nsa.dataset import TakeRecord, load_take_audio

    voice = rng.normal(0, 0.1, 9600)  # 1 s at 9.6 kHz (160 samples per 60 fps frame)
    m = Motion(("A", "B", "C"), rng.normal(size=(60, 3, 3)), 60.0)
    path = write_c3d_with_analog(tmp_path / "t.c3d", m, {"Mic": voice}, 9600.0)
    rec = TakeRecord("t", "P", "", "laugh", 1, path, path, audio_channel="Mic")
    a = load_take_audio(rec, 48000)
    assert (a.sr, a.source_sr, a.samples.size) == (48000, 9600, 48000)
    np.testing.assert_allclose(a.samples, resample(voice, 9600, 48000), rtol=1e-5, atol=1e-7)
    low = write_c3d_with_analog(tmp_path / "low.c3d", m, {"Mic": voice[:1200]}, 1200.0)  # 20 per frame
    with pytest.raises(InputError, match="sampled at 1200 Hz; audio needs at least 8000 Hz") as e:
        load_take_audio(replace(rec, audio=low, motion=low), 48000)
    assert "\n" not in str(e.value)


def test_a_wrong_channel_is_a_one_line_error_listing_the_channels(voiced) -> None:
    r = Dataset.load(voiced).takes[0]
    with pytest.raises(InputError, match=r"no analog channel 'Voice'; the file's channels: Fz1, Mic") as e:
        load_take(replace(r, audio_channel="Voice"))
    assert "\n" not in str(e.value) and str(r.motion) in str(e.value)


def test_bad_audio_columns_are_one_line_errors_naming_the_row(voiced, small_corpus, tmp_path) -> None:
    text = (voiced / "manifest.csv").read_text()
    first = Dataset.load(voiced).takes[0]
    (tmp_path / "manifest.csv").write_text(text.replace(",c3d:Mic,", ",c3d:,", 1))
    with pytest.raises(InputError, match=f"line 2 \\({first.take_id}\\): audio = 'c3d:' names no channel"):
        Dataset.load(tmp_path)
    wav = Dataset.load(small_corpus).takes[0]  # the corpus's C3D carries no analog channel
    with pytest.raises(InputError, match="the C3D holds no analog channels, so no audio channel 'Mic'"):
        load_take(replace(wav, audio=wav.motion, audio_channel="Mic"))


def test_a_take_trains_from_the_analog_voice_as_from_the_wav(voiced, small_corpus, tmp_path) -> None:
    """The same takes, voice from the C3D or from the WAV: the same bank up to float32 rounding."""
    from nsa.hmm.bank import Bank
    from nsa.hmm.train import train_bank

    lab, wav = Dataset.load(voiced), Dataset.load(small_corpus)
    opts = dict(mode="action", n_states=3, seed=0, n_jobs=1, params={"n_restarts": 1, "n_iter": 5})
    train_bank(lab, **opts).save(tmp_path / "b")
    analog = Bank.load(tmp_path / "b")
    ref = train_bank(wav, records=[wav.get(r.take_id) for r in lab.takes], **opts)
    assert analog.names == ref.names
    worst = max(float(np.max(np.abs(getattr(analog.model(n), part) - getattr(ref.model(n), part))))
                for n in ref.names for part in ("means_", "audio_means_"))
    print(f"[c3d audio] largest difference of a state mean (visual or audio), C3D voice vs WAV voice: {worst:.2e}")
    assert worst < 1e-3


def test_the_real_mocap_folder_holds_no_analog_audio(shared_data, tmp_path) -> None:
    """../shared/data/mocap (AnimFace) is marker CSVs only: a user pointing audio = c3d:Mic at one
    is told, in one line, that the motion is no C3D."""
    src = shared_data / "mocap" / "JawMoCap.csv"
    assert not list((shared_data / "mocap").rglob("*.c3d"))
    (tmp_path / "manifest.csv").write_text(f"performer,action,audio,motion,mapping\nAF,laugh,c3d:Mic,{src},animface41\n")
    with pytest.raises(InputError, match="reads a C3D's analog channel, but the motion file is .csv 'JawMoCap.csv'") as e:
        Dataset.load(tmp_path)
    assert "\n" not in str(e.value)


def _small_bank(small_corpus: Path, lab: Dataset, tmp_path: Path) -> Path:
    """A small action bank on the WAV takes behind ``lab`` (its default classifier is cached once)."""
    from nsa.hmm.train import train_bank

    wav = Dataset.load(small_corpus)
    return train_bank(wav, records=[wav.get(r.take_id) for r in lab.takes], mode="action", n_states=3, seed=0,
                      n_jobs=1, params={"n_restarts": 1, "n_iter": 5}).save(tmp_path / "bank")


def test_synth_and_replay_take_their_clip_from_a_c3d_analog_channel(voiced, small_corpus, tmp_path, capsys) -> None:
    """``nsa synth BANK take.c3d:Mic`` and ``nsa replay take.c3d:Mic``: the voice read from the C3D's
    channel, as the manifest's ``audio = c3d:Mic`` reads it; the same motion and events as from the WAV
    the channel was written from (markers within float32 rounding of the voice: 1e-3 mm)."""
    import json

    from nsa.cli import main

    lab, wav = Dataset.load(voiced), Dataset.load(small_corpus)
    bank = _small_bank(small_corpus, lab, tmp_path)
    take = lab.takes[0]
    clips = {"c3d": f"{take.motion}:Mic", "wav": str(wav.get(take.take_id).audio)}
    motions, events = {}, {}
    for kind, clip in clips.items():
        assert main(["-q", "synth", str(bank), clip, "-o", str(tmp_path / f"{kind}.c3d")]) == 0
        motions[kind] = read_motion(tmp_path / f"{kind}.c3d").points
        capsys.readouterr()
        assert main(["-q", "replay", clip, "--model", str(bank), "--backend", "mock", "--fast", "--json",
                     "--out", str(tmp_path / f"r-{kind}")]) == 0
        doc = json.loads(capsys.readouterr().out)
        events[kind] = [(e["action"], e["animated"]) for e in doc["events"]]
    worst = float(np.max(np.abs(motions["c3d"] - motions["wav"])))
    with capsys.disabled():
        print(f"[c3d audio] synth from take.c3d:Mic vs the WAV: largest marker difference {worst:.1e} mm; "
              f"replay events {events['c3d']}")
    assert motions["c3d"].shape == motions["wav"].shape and worst <= 1e-3
    assert events["c3d"] == events["wav"] and events["c3d"]
    assert main(["-q", "synth", str(bank), f"{take.motion}:Voice", "-o", str(tmp_path / "x.c3d")]) == 1
    err = capsys.readouterr().err.strip()
    assert "no analog channel 'Voice'; the file's channels: Fz1, Mic" in err and "\n" not in err


# --- the level: relative to the converter's full scale, as a WAV's samples are --------------------
BOARD_V = 10.0  # a +/-10 V analog board


def _board_c3d(tmp: Path, name: str, counts: np.ndarray, sr: int, *, bits: int, offset: int = 0) -> Path:
    """``counts`` (whole ADC counts around the board's zero) as the integer C3D a capture system
    writes: 16-bit words ``counts + offset``, SCALE in volts per count of a ``bits``-bit
    +/-10 V board, ANALOG:BITS ``bits``; 1 s of three still markers per 60 frames."""
    step = BOARD_V / 2 ** (bits - 1)
    frames = int(np.ceil(counts.size * 60 / sr))
    m = Motion(("A", "B", "C"), np.tile(np.array([[0.0, 0, 0], [50, 0, 0], [0, 50, 0]]), (frames, 1, 1)), 60.0)
    f = write_c3d_with_analog(tmp / f"{name}-f.c3d", m, {"Mic": (counts + offset) * step}, float(sr), scale=[step],
                              bits=bits)
    if offset:
        _set_offsets(f, (offset,))
    return to_integer_c3d(f, tmp / f"{name}.c3d", point_scale=0.01)


def test_a_quiet_voice_in_a_c3d_is_at_the_wavs_level_and_replays_with_its_events(voiced, small_corpus, tmp_path,
                                                                                  capsys) -> None:
    """A voice at -30 dBFS (peak) of a 16-bit +/-10 V board (0.32 V) and the same counts in a
    PCM_16 WAV: the same samples (the volts were 10x them: 20 dB louder against the front end's
    -70 dBFS minimum floor) and nsa replay --json's events."""
    import json

    import soundfile as sf

    from nsa.cli import main
    from nsa.io.audio import load_audio

    wav = Dataset.load(small_corpus)
    take = wav.get(Dataset.load(voiced).takes[0].take_id)
    voice = load_audio(take.audio, None).samples.astype(np.float64)
    counts = np.round(voice / np.max(np.abs(voice)) * 10 ** (-30 / 20) * 2 ** 15)
    sf.write(tmp_path / "quiet.wav", counts.astype(np.int16), 48000, subtype="PCM_16")
    c3d = _board_c3d(tmp_path, "quiet", counts, 48000, bits=16)
    a, b = load_audio(f"{c3d}:Mic"), load_audio(tmp_path / "quiet.wav")
    assert a.samples.size >= b.samples.size and a.clipped_fraction == b.clipped_fraction == 0.0
    np.testing.assert_allclose(a.samples[: b.samples.size], b.samples, rtol=0, atol=1e-6)
    assert 20 * np.log10(np.max(np.abs(a.samples))) == pytest.approx(-30, abs=0.01)
    assert np.max(np.abs(read_c3d_analog(c3d, "Mic").samples)) == pytest.approx(BOARD_V * 10 ** (-30 / 20), rel=1e-3)
    bank = _small_bank(small_corpus, Dataset.load(voiced), tmp_path)
    events = {}
    for kind, clip in {"c3d": f"{c3d}:Mic", "wav": str(tmp_path / "quiet.wav")}.items():
        capsys.readouterr()
        assert main(["-q", "replay", clip, "--model", str(bank), "--backend", "mock", "--fast", "--json",
                     "--out", str(tmp_path / f"r-{kind}")]) == 0
        doc = json.loads(capsys.readouterr().out)
        events[kind] = [(e["action"], e["animated"], round(e["start_s"], 3), round(e["end_s"], 3)) for e in doc["events"]]
    with capsys.disabled():
        print(f"[c3d audio] -30 dBFS voice: replay events from the C3D {events['c3d']}, from the WAV {events['wav']}")
    assert events["c3d"] == events["wav"] and events["c3d"]


def test_a_channel_above_one_volt_is_not_clipped_and_one_at_the_rails_is(tmp_path, rng, caplog) -> None:
    """A 12-bit board (offset binary: OFFSET 2048, BITS 12). A voice peaking at 3 V of +/-10 V is 3.0
    in volts (beyond a WAV's unit range) but 0.3 of the board's full scale: not clipped. The same
    board driven to its rails (-2048 / +2047 counts) is."""
    from nsa.io.audio import load_audio

    t = np.arange(9600) / 9600
    tone = np.sin(2 * np.pi * 220 * t) + 0.01 * rng.normal(size=t.size)
    counts = np.round(0.3 * 2048 * tone / np.max(np.abs(tone)))
    path = _board_c3d(tmp_path, "loud", counts, 9600, bits=12, offset=2048)
    assert np.max(np.abs(read_c3d_analog(path, "Mic").samples)) == pytest.approx(3.0, abs=BOARD_V / 2048)
    a = load_audio(f"{path}:Mic", None)
    assert a.clipped_fraction == 0.0 and np.max(np.abs(a.samples)) == pytest.approx(0.3, abs=1 / 2048)
    np.testing.assert_allclose(a.samples, counts / 2048, rtol=0, atol=1e-6)
    railed = np.clip(np.round(5 * 2048 * tone / np.max(np.abs(tone))), -2048, 2047)
    with caplog.at_level("WARNING"):
        b = load_audio(f"{_board_c3d(tmp_path, 'railed', railed, 9600, bits=12, offset=2048)}:Mic", None)
    assert b.clipped_fraction == pytest.approx(float(np.mean(np.abs(railed) >= 0.999 * 2048)))
    assert b.clipped_fraction > 0.1 and "clipped" in caplog.text


def test_a_float_c3d_without_bits_keeps_its_units_and_an_integer_one_uses_its_word(tmp_path) -> None:
    """No ANALOG:BITS: integer data are relative to the 16-bit word (2**15 counts); float data have
    no known full scale and stay in the channel's units, clipping unmeasured."""
    from nsa.io.audio import load_audio

    counts = np.round(1000 * np.sin(np.arange(9600) / 7.0))
    step = 0.5
    m = Motion(("A", "B", "C"), np.ones((60, 3, 3)), 60.0)
    f = write_c3d_with_analog(tmp_path / "f.c3d", m, {"Mic": counts * step}, 9600.0, scale=[step])
    ch = read_c3d_analog(f, "Mic")
    assert (ch.full_scale, ch.bits) == (0.0, 0)
    np.testing.assert_allclose(load_audio(f"{f}:Mic", None).samples, counts * step, rtol=F32_RTOL)
    i = read_c3d_analog(to_integer_c3d(f, tmp_path / "i.c3d", point_scale=0.01), "Mic")
    assert (i.full_scale, i.bits) == (2 ** 15 * step, 16)
    np.testing.assert_allclose(load_audio(f"{tmp_path / 'i.c3d'}:Mic", None).samples,
                               counts / 2 ** 15, rtol=0, atol=1e-7)


def test_a_board_level_near_silence_is_warned_about(tmp_path, caplog) -> None:
    """Volts stored with SCALE 1 and ANALOG:BITS 16 (a writer that did not mean counts): a 1 V peak
    reads -90 dBFS of the 'board', near silence to the front end: one warning naming the channel."""
    from nsa.io.audio import load_audio

    m = Motion(("A", "B", "C"), np.ones((60, 3, 3)), 60.0)
    voice = np.sin(np.arange(9600) / 5.0)
    f = write_c3d_with_analog(tmp_path / "v.c3d", m, {"Mic": voice}, 9600.0, scale=[1.0], bits=16)
    with caplog.at_level("WARNING"):
        a = load_audio(f"{f}:Mic", None)
    assert np.max(np.abs(a.samples)) == pytest.approx(2.0 ** -15, rel=1e-6)
    assert "v.c3d:Mic peaks at -90.3 dBFS of the board's full scale (ANALOG:BITS 16" in caplog.text
    caplog.clear()
    counts = np.round(voice * 10 ** (-30 / 20) * 2 ** 15)
    with caplog.at_level("WARNING"):
        load_audio(f"{_board_c3d(tmp_path, 'ok', counts, 9600, bits=16)}:Mic", None)
    assert "peaks at" not in caplog.text


def test_training_on_the_board_level_or_on_volts(voiced, small_corpus, tmp_path, capsys) -> None:
    """The same raw counts, normalised (ANALOG:BITS 16 of a +/-10 V board: the WAV's level) or in
    volts (no BITS: 10x, 20 dB up): how far apart the banks' state means are (pre-registered: within
    1e-3, the C3D-vs-WAV test's bound, else the number is the tolerance)."""
    from nsa.hmm.train import train_bank
    from nsa.io.audio import load_audio

    wav = Dataset.load(small_corpus)
    lab = Dataset.load(voiced)
    step = BOARD_V / 2 ** 15
    rows = {"bits": [], "volts": []}
    for kind in rows:
        folder = tmp_path / kind
        folder.mkdir()
        for r in lab.takes:
            src = wav.get(r.take_id)
            voice = load_audio(src.audio, None).samples.astype(np.float64)
            out = write_c3d_with_analog(folder / f"{r.take_id}.c3d", read_motion(src.motion),
                                        {"Mic": np.round(voice * 2 ** 15) * step}, 48000, scale=[step],
                                        bits=16 if kind == "bits" else None)
            rows[kind].append(replace(src, audio=out, motion=out, audio_channel="Mic"))
        write_manifest(folder, rows[kind])
    opts = dict(mode="action", n_states=3, seed=0, n_jobs=1, params={"n_restarts": 1, "n_iter": 5})
    banks = {kind: train_bank(Dataset.load(tmp_path / kind), **opts) for kind in rows}
    ref = train_bank(wav, records=[wav.get(r.take_id) for r in lab.takes], **opts)
    worst = {(kind, part): max(float(np.max(np.abs(getattr(b.model(n), part) - getattr(ref.model(n), part))))
                               for n in ref.names)
             for kind, b in banks.items() for part in ("means_", "audio_means_")}
    with capsys.disabled():
        print("[c3d audio] largest state-mean difference to the WAV bank (visual, audio): board level "
              f"{worst['bits', 'means_']:.2e}, {worst['bits', 'audio_means_']:.2e}; volts (+20 dB) "
              f"{worst['volts', 'means_']:.2e}, {worst['volts', 'audio_means_']:.2e}")
    assert worst["bits", "means_"] < 1e-3 and worst["bits", "audio_means_"] < 1e-3
