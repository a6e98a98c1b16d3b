"""Videos of rendered frames: MP4 (H.264, yuv420p, through the ffmpeg binary that the
``imageio-ffmpeg`` wheel ships) or an animated GIF (Pillow), chosen by the file's suffix.

Frames are (H, W, 3) uint8 images, all of one size: a (T, H, W, 3) array or any iterable of
them (a generator renders and encodes one frame at a time). H.264 in yuv420p needs an even
width and height: an odd size is padded by one row / column repeating the edge (the
background). A GIF stores frame durations in hundredths of a second (30 fps plays at 33.3)
and Pillow stores identical consecutive frames once, their durations summed.
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterable, Iterator
from itertools import chain
from pathlib import Path

import imageio_ffmpeg
import numpy as np
from PIL import Image, UnidentifiedImageError

from shapespace.errors import InputError
from shapespace.store.atomic import atomic_path, check_replaceable

#: the video formats, by file suffix
VIDEO_FORMATS = {".mp4": "mp4", ".gif": "gif"}
#: bounds of a video's frame rate and of its frames' side in pixels (the CLI's --fps, --video-size)
FPS_RANGE = (1, 60)
SIZE_RANGE = (32, 1024)
#: (width, height) of a video's frames unless asked otherwise
VIDEO_SIZE = (320, 320)


def video_format(path: str | Path) -> str:
    """"mp4" or "gif" from ``path``'s suffix; any other: an InputError naming the file."""
    suffix = Path(path).suffix.lower()
    if suffix not in VIDEO_FORMATS:
        raise InputError(path, f"unknown video format {suffix or '(no suffix)'!r}: expected .mp4 or .gif")
    return VIDEO_FORMATS[suffix]


def _check_fps(fps: float) -> float:
    fps = float(fps)
    if not FPS_RANGE[0] <= fps <= FPS_RANGE[1]:
        raise InputError("--fps", f"must be from {FPS_RANGE[0]} to {FPS_RANGE[1]} frames per second, got {fps:g}")
    return fps


def check_video(path: str | Path, fps: float, size: tuple[int, int]) -> str:
    """Check a video's file name, frame rate and frame size (``(width, height)``) before any
    work: the format ("mp4" or "gif"), or an InputError naming the file or option."""
    fmt = video_format(path)
    check_replaceable(path)
    _check_fps(fps)
    lo, hi = SIZE_RANGE
    if len(size) != 2 or not all(lo <= int(s) <= hi for s in size):
        raise InputError("--video-size", f"must be from {lo} to {hi} pixels, got {'x'.join(str(s) for s in size)}")
    return fmt


def _frames(frames: Iterable[np.ndarray] | np.ndarray) -> Iterator[np.ndarray]:
    """The frames as contiguous (H, W, 3) uint8 arrays, all of the first one's size."""
    shape = None
    for i, f in enumerate(frames):
        a = np.asarray(f)
        if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3 or a.shape[0] < 1 or a.shape[1] < 1:
            raise ValueError(f"video frame {i}: expected an (H, W, 3) uint8 image, got {a.dtype} {a.shape}")
        if shape is None:
            shape = a.shape
        elif a.shape != shape:
            raise ValueError(f"video frame {i}: size {a.shape[1]}x{a.shape[0]}, the first was {shape[1]}x{shape[0]}")
        yield np.ascontiguousarray(a)


def _even(a: np.ndarray) -> np.ndarray:
    """Pad an odd height / width by one edge row / column (H.264 in yuv420p needs even sizes)."""
    ph, pw = a.shape[0] % 2, a.shape[1] % 2
    return np.pad(a, ((0, ph), (0, pw), (0, 0)), mode="edge") if ph or pw else a


def _encode_mp4(path: Path, frames: Iterator[np.ndarray], fps: float) -> int:
    first = next(frames, None)
    if first is None:
        raise ValueError("a video needs at least one frame")
    first = _even(first)
    h, w = first.shape[:2]
    writer = imageio_ffmpeg.write_frames(
        str(path), (w, h), pix_fmt_in="rgb24", pix_fmt_out="yuv420p", fps=fps, quality=7,
        macro_block_size=1,  # sizes are even already: no rescaling
        ffmpeg_log_level="error", output_params=["-movflags", "+faststart"])
    n = 0
    try:
        writer.send(None)  # starts ffmpeg
        for f in chain([first], (_even(f) for f in frames)):
            writer.send(f)
            n += 1
    finally:
        writer.close()  # flushes and waits for ffmpeg (or stops it on an error)
    return n


def _encode_gif(path: Path, frames: Iterator[np.ndarray], fps: float) -> int:
    first = next(frames, None)
    if first is None:
        raise ValueError("a video needs at least one frame")
    count = [1]

    def rest() -> Iterator[Image.Image]:
        for f in frames:
            count[0] += 1
            yield Image.fromarray(f)

    Image.fromarray(first).save(path, format="GIF", save_all=True, append_images=rest(),
                                duration=round(1000 / fps), loop=0)
    return count[0]


def _encode(path: Path, frames, fps: float, fmt: str) -> int:
    fps = _check_fps(fps)
    it = _frames(frames)
    return _encode_mp4(path, it, fps) if fmt == "mp4" else _encode_gif(path, it, fps)


def write_video(path: str | Path, frames: Iterable[np.ndarray] | np.ndarray, fps: float = 30.0) -> int:
    """Write ``frames`` as a video at ``fps`` frames per second, MP4 or GIF by ``path``'s suffix,
    atomically (a temporary file beside ``path``, then renamed); returns the frames written."""
    fmt = video_format(path)
    with atomic_path(path) as tmp:
        return _encode(tmp, frames, fps, fmt)


def video_bytes(frames: Iterable[np.ndarray] | np.ndarray, fps: float = 30.0, fmt: str = "mp4") -> bytes:
    """The encoded video (``fmt`` "mp4" or "gif") of ``frames`` at ``fps``, in memory."""
    if fmt not in VIDEO_FORMATS.values():
        raise InputError("format", f"unknown video format {fmt!r}: expected mp4 or gif")
    with tempfile.TemporaryDirectory(prefix="shapespace-video-") as tmp:
        f = Path(tmp) / f"video.{fmt}"
        _encode(f, frames, fps, fmt)
        return f.read_bytes()


def read_video_info(path: str | Path) -> tuple[int, int, int, float]:
    """(frames, width, height, frames per second) of an MP4 (decoded by ffmpeg) or GIF file."""
    fmt = video_format(path)
    if not Path(path).is_file():
        raise InputError(path, "no such video file")
    if fmt == "gif":
        try:
            with Image.open(path) as im:
                n, (w, h) = im.n_frames, im.size
                durations = []
                for i in range(n):
                    im.seek(i)
                    durations.append(im.info.get("duration", 0))
        except (UnidentifiedImageError, OSError, EOFError) as e:
            raise InputError(path, f"not a readable GIF ({e})") from None
        first = durations[0] if durations else 0
        return n, w, h, (1000.0 / first if first else 0.0)
    try:
        reader = imageio_ffmpeg.read_frames(str(path))
        meta = next(reader)
        reader.close()
        n, _ = imageio_ffmpeg.count_frames_and_secs(str(path))
    except (OSError, RuntimeError, StopIteration) as e:
        raise InputError(path, f"not a readable video ({str(e).strip().splitlines()[-1] if str(e).strip() else e})") from None
    w, h = meta["size"]
    return int(n), int(w), int(h), float(meta["fps"])


__all__ = ["FPS_RANGE", "SIZE_RANGE", "VIDEO_FORMATS", "check_video", "read_video_info", "video_bytes", "video_format", "write_video"]
