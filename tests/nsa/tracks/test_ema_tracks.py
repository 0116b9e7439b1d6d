"""../shared/data/ema (a tiny real audio + articulator pair) as a tracks data set through the
CLI: EMA sensor coordinates as named channels, 100 Hz resampled to 60 fps. The files are read
where they are (the manifest points at them), never copied."""

from __future__ import annotations

import json

from nsa.cli import main
from nsa.io.mocap import read_tracks


# ~5 s idle (~20 s at load 15): the real CLI train and synth on the only real AV pair there is
def test_ema_trains_and_synthesises_as_tracks(shared_data, tmp_path, capsys) -> None:
    ema = shared_data / "ema"
    rows = [f"{p}_S01,{p},{p[0]},speech,1,{ema}/{p}_B01_S01_R01_N_audio.wav,"
            f"{ema}/{p}_B01_S01_R01_N_ema_100Hz.csv,tracks,*_x *_y *_z" for p in ("F01", "M01")]
    data = tmp_path / "ema"
    data.mkdir()
    (data / "manifest.csv").write_text(
        "take_id,performer,sex,action,take,audio,motion,kind,channels\n" + "\n".join(rows) + "\n")
    bank = tmp_path / "bank"
    assert main(["-q", "train", str(data), "-o", str(bank), "--states", "3", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["models"] == 2
    out = tmp_path / "m01.csv"
    assert main(["-q", "synth", str(bank), str(ema / "M01_B01_S01_R01_N_audio.wav"), "-o", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    back = read_tracks(out)
    assert len(back.names) == 24 and back.names[:3] == ("TR_x", "TB_x", "TT_x")  # 8 sensors x 3 axes
    assert len(back.values) == summary["frames"] and 150 < summary["frames"] < 170  # ~2.7 s at 60 fps
    src = read_tracks(ema / "M01_B01_S01_R01_N_ema_100Hz.csv", back.names)
    # in the sensors' own millimetres, within the range the sensors span
    lo, hi = src.values.min(0) - 20, src.values.max(0) + 20
    assert ((back.values >= lo) & (back.values <= hi)).mean() > 0.95
