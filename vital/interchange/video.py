"""MP4 in and out through FFmpeg (the executable imageio-ffmpeg ships): encode an episode's frames,
join episodes by stream copy, decode a file's frames, read a stream's facts.

LeRobot's encoder settings are the defaults (libsvtav1, yuv420p, a keyframe every 2 frames, CRF 30,
preset 12), so a dataset written here decodes as one of LeRobot's own: frame i of an episode at
``from_timestamp + i / fps`` of its file.
"""

from __future__ import annotations

import re
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

import numpy as np


class Encoder(NamedTuple):
    ffmpeg_name: str
    g: int  # frames between keyframes
    crf: int
    preset: int | str
    extra: tuple[str, ...] = ()


#: --video-codec: LeRobot's names (libsvtav1 with LeRobot's settings; the others at similar quality)
CODECS = {
    "libsvtav1": Encoder("libsvtav1", 2, 30, 12, ("-svtav1-params", "fast-decode=0")),
    "h264": Encoder("libx264", 2, 23, "medium"),
    "hevc": Encoder("libx265", 2, 28, "medium", ("-x265-params", "log-level=error")),
}
PIX_FMT = "yuv420p"


def ffmpeg() -> str:
    import imageio_ffmpeg

    return imageio_ffmpeg.get_ffmpeg_exe()


def _run(args: list[str], what: str, stdin: bytes | None = None) -> subprocess.CompletedProcess:
    done = subprocess.run([ffmpeg(), "-hide_banner", "-loglevel", "error", *args], input=stdin, capture_output=True)
    if done.returncode != 0:
        raise ValueError(f"{what}: ffmpeg failed: {done.stderr.decode(errors='replace').strip()[-400:]}")
    return done


def encode(frames: np.ndarray, path: Path, fps: int, codec: str = "libsvtav1") -> None:
    """(T, H, W, 3) uint8 RGB frames -> an MP4 at ``fps`` (H and W even: yuv420p)."""
    if codec not in CODECS:
        raise ValueError(f"video codec {codec!r}: one of {', '.join(CODECS)}")
    t, h, w, _ = frames.shape
    if h % 2 or w % 2:
        raise ValueError(f"video {path}: {h} x {w} frames; yuv420p needs an even height and width")
    enc = CODECS[codec]
    _run(["-y", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}", "-r", str(fps), "-i", "-",
          "-c:v", enc.ffmpeg_name, "-g", str(enc.g), "-crf", str(enc.crf), "-preset", str(enc.preset), *enc.extra,
          "-pix_fmt", PIX_FMT, "-movflags", "+faststart", str(path)],
         f"encoding {path}", stdin=np.ascontiguousarray(frames, dtype=np.uint8).tobytes())


def concatenate(parts: list[Path], path: Path) -> None:
    """MP4s of one codec, size and rate joined end to end without re-encoding (as LeRobot does)."""
    listing = path.with_suffix(".ffconcat")
    listing.write_text("ffconcat version 1.0\n" + "".join(f"file '{p.resolve()}'\n" for p in parts))
    try:
        _run(["-y", "-f", "concat", "-safe", "0", "-i", str(listing), "-c", "copy", "-movflags", "+faststart",
              str(path)], f"joining {len(parts)} episodes into {path}")
    finally:
        listing.unlink()


def probe(path: Path) -> dict:
    """The video stream's codec, pixel format, size, rate and duration (s), from its header."""
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(path))
    try:
        meta = next(reader)
    finally:
        reader.close()
    # the codec as FFmpeg names it, e.g. "av1 (libdav1d)": its first word is the canonical name
    codec = re.split(r"[\s(]", meta.get("codec", "") or "?")[0]
    return {"codec": codec, "pix_fmt": (meta.get("pix_fmt") or "").split("(")[0].strip(),
            "width": int(meta["size"][0]), "height": int(meta["size"][1]), "fps": float(meta["fps"]),
            "duration": float(meta.get("duration") or 0.0)}


def frame_count(path: Path) -> int:
    """The number of frames in the file, counted by decoding it (a header's count can be wrong)."""
    import imageio_ffmpeg

    return int(imageio_ffmpeg.count_frames_and_secs(str(path))[0])


def frame_times(path: Path) -> np.ndarray:
    """Each frame's presentation time (s) as FFmpeg's decoder gives it (the showinfo filter)."""
    done = subprocess.run([ffmpeg(), "-hide_banner", "-i", str(path), "-vf", "showinfo", "-f", "null", "-"],
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise ValueError(f"{path}: ffmpeg could not decode it: {done.stderr.strip()[-400:]}")
    return np.array([float(m) for m in re.findall(r"pts_time:\s*([0-9.]+)", done.stderr)])


def decode(path: Path) -> Iterator[np.ndarray]:
    """Every frame of an MP4 as (H, W, 3) uint8 RGB, in order."""
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(path), pix_fmt="rgb24")
    meta = next(reader)
    width, height = meta["size"]
    try:
        for buffer in reader:
            yield np.frombuffer(buffer, np.uint8).reshape(height, width, 3)
    finally:
        reader.close()


def describe(probed: dict, codec: str) -> dict:
    """A video feature's ``info`` as LeRobot writes it (`get_video_info`, v0.6 keys included)."""
    enc = CODECS[codec]
    return {"video.height": probed["height"], "video.width": probed["width"], "video.codec": probed["codec"],
            "video.pix_fmt": probed["pix_fmt"], "video.is_depth_map": False, "video.fps": int(round(probed["fps"])),
            "video.channels": 3, "has_audio": False, "is_depth_map": False,
            "video.g": enc.g, "video.crf": enc.crf, "video.preset": enc.preset, "video.fast_decode": 0,
            "video.video_backend": "pyav", "video.extra_options": {}}
