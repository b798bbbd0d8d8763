"""MP4 writing through imageio-ffmpeg: H.264 (``libx264``), ``yuv420p`` (plays everywhere), even frame sizes."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

# ffmpeg is started without a preexec_fn (imageio-ffmpeg's os.setpgrp otherwise), so without a fork that runs Python's
# at-fork handlers: an interrupt landing in logging's at-fork handling left its lock held, viser's thread blocked on
# it and `drops export` hung forever with the scene lock (issue 30). ffmpeg then gets a terminal's Ctrl-C too.
os.environ["IMAGEIO_FFMPEG_NO_PREVENT_SIGINT"] = "1"


def to_uint8(frame) -> np.ndarray:
    """[H, W, 3] float in [0, 1] or uint8 → uint8."""
    f = np.asarray(frame)
    if f.dtype != np.uint8:
        f = (np.clip(f, 0, 1) * 255 + 0.5).astype(np.uint8)
    return f[..., :3]


def even_pad(frame: np.ndarray) -> np.ndarray:
    """Pad the bottom/right by edge replication to even height and width (yuv420p needs them)."""
    h, w = frame.shape[:2]
    return np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge") if (h % 2 or w % 2) else frame


def write_mp4(path, frames, fps: float = 10.0, quality_crf: int = 18) -> Path:
    """Write RGB frames ([H, W, 3] uint8 or float in [0, 1], all the same size) to an H.264 MP4. Returns the path."""
    import imageio_ffmpeg

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    frames = iter(frames)
    first = even_pad(to_uint8(next(frames)))
    h, w = first.shape[:2]
    writer = imageio_ffmpeg.write_frames(
        str(path),
        (w, h),
        fps=float(fps),
        codec="libx264",
        pix_fmt_in="rgb24",
        pix_fmt_out="yuv420p",
        macro_block_size=1,
        quality=None,
        output_params=["-crf", str(int(quality_crf))],
        ffmpeg_log_level="error",
    )
    writer.send(None)
    try:
        writer.send(np.ascontiguousarray(first))
        for f in frames:
            f = even_pad(to_uint8(f))
            if f.shape[:2] != (h, w):
                raise ValueError(f"MP4 frames must share one size: {f.shape[:2]} vs {(h, w)}")
            writer.send(np.ascontiguousarray(f))
    finally:
        writer.close()
    return path


def count_frames(path) -> int:
    """Number of decodable frames of a video (decodes it)."""
    import imageio_ffmpeg

    gen = imageio_ffmpeg.read_frames(str(path))
    next(gen)  # metadata
    n = sum(1 for _ in gen)
    return n
