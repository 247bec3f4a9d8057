"""Episodes as pictures: annotated frames and MP4/GIF files (no ROS).

:func:`annotate` draws a frame of :func:`era_sim.render.render_rgb` with the
angle, goal (or reference), step and return written on it;
:func:`write_video` writes frames to ``.mp4`` (imageio-ffmpeg's bundled
ffmpeg, H.264) or ``.gif`` (Pillow), chosen by the file's suffix.
:class:`FrameState` is one state to draw, from an env (``era video``'s
episode mode) or an ``actuator_state`` message of a bag.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, List, Optional, Sequence

import numpy as np
from PIL import Image, ImageDraw

from .params import ActuatorParams
from .render import render_rgb

__all__ = ["FrameState", "annotate", "write_video", "VIDEO_SUFFIXES"]

VIDEO_SUFFIXES = (".mp4", ".gif")


@dataclass
class FrameState:
    """One arm state to draw, with what the caption says."""

    clutches: int
    spring_displacement: Sequence[float]
    angle: float
    goal: float
    step: int
    episode_return: float
    episode: int = 0
    reference: Optional[float] = None


def annotate(params: ActuatorParams, s: FrameState) -> np.ndarray:
    """(H, W, 3) uint8: the arm drawn, and a caption of angle, goal, step, return."""
    target = s.goal if s.reference is None else s.reference
    img = Image.fromarray(render_rgb(params, s.clutches, s.spring_displacement, s.angle, target))
    d = ImageDraw.Draw(img)

    def deg(v: float) -> str:
        return f"{math.degrees(v):6.1f}" if math.isfinite(v) else "   n/a"

    what = "reference" if s.reference is not None else "goal"
    lines = [f"episode {s.episode}  step {s.step}", f"angle {deg(s.angle)} deg",
             f"{what} {deg(target)} deg", f"return {s.episode_return:9.2f}"]
    for i, text in enumerate(lines):
        d.text((10, 10 + 14 * i), text, fill=(0, 0, 0))
    return np.asarray(img, dtype=np.uint8)


def write_video(frames: Iterable[np.ndarray], path, fps: float = 20.0) -> int:
    """Write frames to ``path`` (``.mp4`` or ``.gif``); returns the frame count.
    Raises ``ValueError`` for another suffix or no frames (nothing written)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise ValueError(f"video: {path} must end in one of {VIDEO_SUFFIXES}")
    if not (math.isfinite(fps) and 0 < fps <= 1000):
        raise ValueError(f"video: fps must be in (0, 1000], got {fps}")
    frames: List[np.ndarray] = list(frames)
    if not frames:
        raise ValueError("video: no frames to write")
    import imageio.v2 as imageio  # only a video needs it
    tmp = path.with_name(path.name + ".part" + suffix)
    try:
        if suffix == ".gif":
            # Pillow's writer: duration per frame in ms; loop forever
            imageio.mimsave(tmp, frames, format="GIF", duration=1000.0 / fps, loop=0)
        else:
            # macro_block_size 8: the 600x400 frames need no resizing
            with imageio.get_writer(tmp, format="FFMPEG", fps=fps, codec="libx264",
                                    macro_block_size=8, pixelformat="yuv420p") as w:
                for f in frames:
                    w.append_data(f)
        tmp.replace(path)            # a half-written file never takes the name
    finally:
        tmp.unlink(missing_ok=True)
    return len(frames)
