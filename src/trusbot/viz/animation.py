"""Animate a joint trajectory (e.g. an insertion sampled from the twin) as a GIF or MP4.

Written with matplotlib's animation writers (PillowWriter for ``.gif``, FFMpegWriter
for ``.mp4`` where ffmpeg is installed), one frame per sample, into a temporary
file and then atomically into place (:func:`trusbot.io.atomic.write_bytes_atomic`).
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path
from typing import cast

import numpy as np
from matplotlib import animation
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # type: ignore[import-untyped]
from PIL import Image

from ..errors import TrusbotError
from ..io.atomic import write_bytes_atomic
from ..params import Calibration, RobotGeometry
from .draw import PoseStyle, draw_plan_extras, draw_robot, legend_handles, new_axes, set_equal_aspect
from .motion import Motion
from .scene import SceneOptions, robot_scene

__all__ = ["write_animation", "ANIMATION_SUFFIXES", "frame_indices"]

ANIMATION_SUFFIXES = (".gif", ".mp4")


def frame_indices(n_samples: int, max_frames: int) -> np.ndarray:
    """At most ``max_frames`` sample indices, evenly spread, always the first and the last."""
    if n_samples <= max_frames:
        return np.arange(n_samples)
    return np.unique(np.round(np.linspace(0, n_samples - 1, max_frames)).astype(int))


class _BlitPillowWriter(animation.PillowWriter):
    """PillowWriter that takes the frame already rendered on the Agg canvas (blitted)."""

    _palette: Image.Image | None = None

    def grab_frame(self, **savefig_kwargs):
        rgba = np.asarray(cast(FigureCanvasAgg, self.fig.canvas).buffer_rgba())
        frame = Image.fromarray(rgba[..., :3].copy(), "RGB")
        # One palette for the whole film, from its first frame (the colours do not change
        # as the robot moves), applied without dithering: fast, and no flicker between frames.
        if self._palette is None:
            self._palette = frame.quantize(256, method=Image.Quantize.FASTOCTREE)
        frame = frame.quantize(palette=self._palette, dither=Image.Dither.NONE)
        # PillowWriter.finish saves the frames it keeps in _frames
        self._frames.append(frame)  # type: ignore[attr-defined]


class _BlitFFMpegWriter(animation.FFMpegWriter):
    """FFMpegWriter fed with the frame already rendered on the Agg canvas (blitted)."""

    def grab_frame(self, **savefig_kwargs):
        frame = bytes(cast(FigureCanvasAgg, self.fig.canvas).buffer_rgba())
        self._proc.stdin.write(frame)  # type: ignore[attr-defined]


def _writer(suffix: str, fps: int):
    if suffix == ".gif":
        return _BlitPillowWriter(fps=fps)
    if not animation.writers.is_available("ffmpeg"):
        raise TrusbotError("writing .mp4 needs ffmpeg, which is not installed here; write a .gif instead")
    return _BlitFFMpegWriter(fps=fps, codec="h264", extra_args=["-pix_fmt", "yuv420p"])


def _depth_order(artist) -> float:
    """Draw filled surfaces first, then lines, then labels (they must stay readable)."""
    if isinstance(artist, Poly3DCollection):
        return 0.0
    return 2.0 if hasattr(artist, "get_text") else 1.0


def write_animation(motion: Motion, path: str | Path, geometry: RobotGeometry = RobotGeometry(),
                    calibration: Calibration | None = None, *, target_mm=None, path_mm=None,
                    insertion_point_mm=None, workspace: bool = False, fps: int = 8,
                    max_frames: int = 60, dpi: int = 80, size_in=(10.0, 5.6), hold_frames: int = 4,
                    options: SceneOptions = SceneOptions()) -> int:
    """Write the robot moving through ``motion`` to ``path`` (``.gif`` or ``.mp4``).

    Parameters
    ----------
    motion : Motion
        Joint samples, e.g. from :func:`~trusbot.viz.motion.record_insertion`.
    path : path
        Output file; its suffix picks the writer.
    geometry : RobotGeometry
    calibration : Calibration, optional
        The model drawn (nominal when omitted).
    target_mm, path_mm, insertion_point_mm : array_like, optional
        Drawn as in :func:`~trusbot.viz.draw.robot_figure`.
    workspace : bool
        Also draw the insertion circles and cones.
    fps : int
        Playback frames per second.
    max_frames : int
        The samples are thinned evenly to at most this many frames (first and last kept).
    dpi : int
        Pixels per inch of ``size_in`` (the defaults give 800 × 448 pixels).
    hold_frames : int
        The last frame is repeated this many more times, so a looping GIF rests at the end.

    Returns
    -------
    int
        Number of frames in the file: for a GIF as read back from it (Pillow merges the
        repeated last frames into one longer frame, so it has ``hold_frames`` fewer than drawn).

    Raises
    ------
    TrusbotError
        An unknown suffix, an empty motion, or ``.mp4`` without ffmpeg.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in ANIMATION_SUFFIXES:
        raise TrusbotError(f"{path}: cannot animate to '{path.suffix or '(no extension)'}'; "
                           f"use one of {', '.join(ANIMATION_SUFFIXES)}")
    if len(motion) == 0:
        raise TrusbotError("nothing to animate: the motion has no samples")
    if max_frames < 2:
        raise TrusbotError(f"max_frames = {max_frames} must be at least 2")
    writer = _writer(suffix, fps)
    idx = frame_indices(len(motion), max_frames)
    fig = Figure(figsize=size_in, dpi=dpi)
    ax = new_axes(fig, rect=(0.0, 0.04, 0.66, 0.90))
    start = draw_robot(ax, motion.joints[0], geometry, calibration,
                       style=PoseStyle("start", "--", 0.3, 1.4), index=0, labels=False,
                       options=options)
    moving = draw_robot(ax, motion.joints[idx[0]], geometry, calibration,
                        style=PoseStyle("robot"), index=1, labels=True, options=options)
    pts = [robot_scene(motion.joints[i], geometry, calibration, options).all_points() for i in idx]
    pts.append(start.scene.all_points())
    ws = draw_plan_extras(ax, pts, geometry, target_mm, path_mm, insertion_point_mm, workspace)
    set_equal_aspect(ax, np.concatenate(pts))
    handles = legend_handles([PoseStyle("start", "--", 0.3, 1.4), PoseStyle("now")],
                             target=target_mm is not None, path=path_mm is not None, workspace=ws,
                             geometry=geometry, calibration=calibration)
    fig.legend(handles=handles, loc="center left", bbox_to_anchor=(0.71, 0.5), fontsize=7.5,
               frameon=False)
    title = fig.suptitle("", fontsize=10, x=0.34, y=0.98, family="monospace")
    frames = list(idx) + [idx[-1]] * max(0, hold_frames)
    # Blitting: the static scene (axes, legend, start pose, target, workspace) is rendered
    # once; each frame restores it and draws only the moving robot and the caption.
    canvas = FigureCanvasAgg(fig)
    animated = [*moving.lines.values(), *moving.polys.values(), *moving.texts.values(), title]
    for artist in animated:
        artist.set_animated(True)
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    with tempfile.TemporaryDirectory(prefix="trusbot-anim-") as tmp:
        tmp_file = Path(tmp) / f"animation{suffix}"
        with writer.saving(fig, str(tmp_file), dpi):
            for i in frames:
                q = motion.joints[i]
                moving.update(q)
                title.set_text(f"{motion.step[i] or 'move':8s} t = {motion.time_s[i]:6.2f} s   "
                               f"probe {math.degrees(q[0]):6.1f}° {q[1]:6.1f} mm   "
                               f"needle {q[7]:6.1f} mm")
                canvas.restore_region(background)
                for poly in moving.polys.values():  # painter's order, far to near
                    poly.do_3d_projection()
                for artist in sorted(animated[:-1], key=_depth_order):
                    ax.draw_artist(artist)
                fig.draw_artist(title)
                writer.grab_frame()
        write_bytes_atomic(path, tmp_file.read_bytes())
        if suffix == ".gif":
            from PIL import Image
            with Image.open(tmp_file) as written:
                return int(getattr(written, "n_frames", 1))
    return len(frames)
