"""MP4 files with sound, through the ffmpeg binary that imageio-ffmpeg ships (no system package).

``VideoWriter`` encodes RGB frames as H.264 and muxes a mono audio track (AAC) from the start,
so frame k is shown at k / fps against the audio's sample k * sr / fps. ``probe`` reads back
what a file holds (the ffprobe facts a test needs: size, frame rate, frame count, streams), and
``decode_audio`` reads its audio track, both with the same binary.
"""

from __future__ import annotations

import re
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sim.errors import RenderError


def ffmpeg_exe() -> str:
    try:
        import imageio_ffmpeg
    except ImportError as e:  # a declared dependency; says what to install if it went missing
        raise RenderError("writing video needs imageio-ffmpeg (pip install imageio-ffmpeg)") from e
    return imageio_ffmpeg.get_ffmpeg_exe()


class VideoWriter:
    """Write (H, W, 3) uint8 frames to ``path`` at ``fps``; with ``audio_wav``, mux that audio,
    cut or padded to the video's length. Use as a context manager; ``close()`` finishes the file."""

    def __init__(self, path: str | Path, width: int, height: int, fps: float, *,
                 audio_wav: str | Path | None = None, crf: int = 20):
        import imageio_ffmpeg  # noqa: F401 - ffmpeg_exe() reports its absence

        if width % 16 or height % 16:
            raise RenderError(f"video size must be a multiple of 16 (H.264 blocks), got {width}x{height}")
        self.path, self.size, self.fps, self.frames = Path(path), (width, height), float(fps), 0
        cmd = [ffmpeg_exe(), "-y", "-v", "error", "-f", "rawvideo", "-pix_fmt", "rgb24",
               "-s", f"{width}x{height}", "-r", _rational(fps), "-i", "-"]
        if audio_wav is not None:
            cmd += ["-i", str(audio_wav), "-map", "0:v:0", "-map", "1:a:0", "-c:a", "aac", "-b:a", "128k",
                    "-af", "apad", "-shortest"]  # pad short audio with silence, never outlast the video
        cmd += ["-c:v", "libx264", "-preset", "veryfast", "-crf", str(crf), "-pix_fmt", "yuv420p",
                "-movflags", "+faststart", "-f", "mp4", str(self.path)]
        self._proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)

    def write(self, frame: np.ndarray) -> None:
        if frame.shape != (self.size[1], self.size[0], 3) or frame.dtype != np.uint8:
            raise RenderError(f"frame {frame.shape} {frame.dtype}: expected ({self.size[1]}, {self.size[0]}, 3) uint8")
        assert self._proc.stdin is not None
        try:
            self._proc.stdin.write(np.ascontiguousarray(frame).tobytes())
        except BrokenPipeError:
            self.close()  # raises with ffmpeg's message
        self.frames += 1

    def close(self) -> None:
        if self._proc.stdin is not None and not self._proc.stdin.closed:
            self._proc.stdin.close()
        err = self._proc.stderr.read().decode(errors="replace") if self._proc.stderr else ""
        if self._proc.wait() != 0:
            raise RenderError(f"ffmpeg could not write {self.path}: {err.strip()[-500:]}")

    def __enter__(self) -> "VideoWriter":
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self._proc.kill()
            self._proc.wait()


def _rational(fps: float) -> str:
    from fractions import Fraction

    return str(Fraction(fps).limit_denominator(1001))


@dataclass(frozen=True)
class Probe:
    width: int
    height: int
    fps: float
    frames: int
    duration_s: float
    audio_codec: str | None
    audio_rate: int | None

    def to_json(self) -> dict[str, Any]:
        return dict(self.__dict__)


def probe(path: str | Path) -> Probe:
    """Size, frame rate, decoded frame count and audio stream of a video file."""
    import imageio_ffmpeg

    path = Path(path)
    out = subprocess.run([ffmpeg_exe(), "-hide_banner", "-i", str(path)], capture_output=True, text=True)
    info = out.stderr
    video = re.search(r"Stream #\S+.*?: Video: .*?(\d{2,5})x(\d{2,5}).*?([\d.]+) fps", info)
    if video is None:
        raise RenderError(f"{path}: no video stream ({info.strip().splitlines()[-1] if info.strip() else 'no output'})")
    audio = re.search(r"Stream #\S+.*?: Audio: (\w+).*?(\d+) Hz", info)
    frames, secs = imageio_ffmpeg.count_frames_and_secs(str(path))
    return Probe(width=int(video.group(1)), height=int(video.group(2)), fps=float(video.group(3)), frames=int(frames),
                 duration_s=float(secs), audio_codec=audio.group(1) if audio else None,
                 audio_rate=int(audio.group(2)) if audio else None)


def decode_audio(path: str | Path, sr: int = 16000) -> np.ndarray:
    """The file's first audio track as mono float32 at ``sr`` (as a player would hear it)."""
    out = subprocess.run([ffmpeg_exe(), "-v", "error", "-i", str(path), "-map", "0:a:0", "-ac", "1", "-ar", str(sr),
                          "-f", "s16le", "-"], capture_output=True)
    if out.returncode != 0:
        raise RenderError(f"{path}: cannot decode its audio ({out.stderr.decode(errors='replace').strip()[-300:]})")
    return np.frombuffer(out.stdout, dtype="<i2").astype(np.float32) / 32768.0
