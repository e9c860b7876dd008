"""Animations of recorded runs: the encounter as it unfolds (GIF, or MP4 with ffmpeg).

Each panel is one run's trajectory arrays (the names of docs/files.md): the USV with
its trail and its tether planar domain (the disc of the largest r_tether over the
obstacles), the HROV with its track, and each vessel's hull with its planar domain
D_obs (ellipse, semi-axes √3L/2, √3B/2). Two panels show a planner's run beside the
reference trajectory of the same encounter. Frames are subsampled in time
(:func:`frame_steps`) and drawn at a low resolution, so that 120 s of encounter stays
near 1 MB. Built on a plain :class:`~matplotlib.figure.Figure` (no ``pyplot``): the
figure is drawn once and each frame blits the moving artists onto it; Pillow encodes a
GIF, ffmpeg an MP4. Nothing here is imported unless an animation is asked for.
"""

from __future__ import annotations

import io
import os
import subprocess
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import animation, rcParams
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Ellipse

from ttavo_jax.config.kit import ConfigError
from ttavo_jax.studies.figures.run import SQRT3, VESSEL_COLORS

Traj = Mapping[str, Any]
Panel = tuple[str, Traj]  # title, trajectory arrays

FRAME_STEP_S = 1.0  # s of encounter between two frames
MAX_FRAMES = 150  # more frames than this: a longer step
FPS = 10  # frames per second of the file (10× real time at the default step)
DPI = 60
PANEL_SIZE = (4.6, 4.2)  # in, one panel
WRITERS = {"gif": "pillow", "mp4": "ffmpeg"}


def animation_format(path: str | os.PathLike, option: str = "--animate") -> str:
    """The writer format named by ``path``'s suffix: ``gif``, or ``mp4`` where ffmpeg
    is installed.

    Raises:
        ConfigError: another suffix, or ``.mp4`` without ffmpeg (one line).
    """
    fmt = Path(path).suffix.lstrip(".").lower()
    if fmt not in WRITERS:
        raise ConfigError(
            str(path), option, f"unsupported animation format {fmt!r} (gif, or mp4)"
        )
    if not animation.writers.is_available(WRITERS[fmt]):
        raise ConfigError(
            str(path), option, f"{fmt} needs {WRITERS[fmt]}, which is not installed"
        )
    return fmt


def frame_steps(t: np.ndarray, frame_step_s: float = FRAME_STEP_S) -> np.ndarray:
    """The recorded steps drawn as frames: every ``frame_step_s`` s from the start
    (a longer step if that gives more than :data:`MAX_FRAMES`), and the last one."""
    t = np.asarray(t)
    dt = float(t[1] - t[0]) if len(t) > 1 else 1.0
    every = max(1, int(round(frame_step_s / dt)))
    every = max(every, -(-len(t) // MAX_FRAMES))
    steps = np.arange(0, len(t), every)
    if steps[-1] != len(t) - 1 and len(steps) < MAX_FRAMES:
        steps = np.append(steps, len(t) - 1)
    return steps


def _extent(panels: Sequence[Panel]) -> tuple[float, float, float, float]:
    """Shared x/y limits of every position of every panel, with a margin (m)."""
    points = []
    for _, traj in panels:
        points += [np.asarray(traj["p_usv"])[:, :2], np.asarray(traj["p_hrov"])[:, :2]]
        p_obs = np.asarray(traj["p_obs"])
        if p_obs.size:
            points.append(p_obs[..., :2].reshape(-1, 2))
    xy = np.concatenate(points)
    lo, hi = np.nanmin(xy, axis=0), np.nanmax(xy, axis=0)
    pad = 0.08 * float(np.max(hi - lo)) + 5.0
    return lo[0] - pad, hi[0] + pad, lo[1] - pad, hi[1] + pad


class _PanelArtists:
    """The moving artists of one panel and how to set them to a step."""

    def __init__(self, ax, title: str, traj: Traj):
        self.traj = {k: np.asarray(traj[k]) for k in _KEYS if k in traj}
        tr = self.traj
        dims = tr["obs_dims"] if "obs_dims" in tr else np.zeros((0, 3))
        self.dims = dims
        p_obs = tr["p_obs"]
        ax.plot(tr["p_hrov"][:, 0], tr["p_hrov"][:, 1], "--", color="0.7", lw=0.8)
        ax.plot(
            tr["p_usv"][:, 0], tr["p_usv"][:, 1], color="tab:blue", lw=0.6, alpha=0.3
        )
        for i in range(dims.shape[0]):
            ax.plot(
                p_obs[:, i, 0], p_obs[:, i, 1], ":", color=VESSEL_COLORS[i % 8], lw=0.8
            )
        (self.usv_trail,) = ax.plot([], [], color="tab:blue", lw=1.4, label="USV")
        (self.usv,) = ax.plot([], [], "o", ms=4, color="tab:blue")
        (self.hrov_trail,) = ax.plot([], [], color="0.3", lw=1.0, label="HROV track")
        (self.hrov,) = ax.plot([], [], "s", ms=3.5, color="0.3")
        self.disc = Circle((0, 0), 0.0, fill=False, ls="--", lw=0.8, color="tab:blue")
        ax.add_patch(self.disc)
        self.domains, self.hulls = [], []
        for i in range(dims.shape[0]):
            color = VESSEL_COLORS[i % 8]
            a, b = SQRT3 * dims[i, 0] / 2, SQRT3 * dims[i, 1] / 2
            dom = Ellipse((0, 0), 2 * a, 2 * b, fc=color, ec=color, alpha=0.25, lw=0.6)
            hull = Ellipse((0, 0), dims[i, 0], dims[i, 1], fc=color, ec="k", lw=0.4)
            self.domains.append(ax.add_patch(dom))
            self.hulls.append(ax.add_patch(hull))
        self.clock = ax.text(
            0.02, 0.97, "", transform=ax.transAxes, va="top", fontsize=8
        )
        ax.set_title(title, fontsize=9)
        self.ax = ax
        self.moving = [
            self.usv_trail, self.usv, self.hrov_trail, self.hrov, self.disc,
            *self.domains, *self.hulls, self.clock,
        ]  # fmt: skip
        for artist in self.moving:  # drawn per frame, not in the background
            artist.set_animated(True)

    def show(self, time_s: float) -> None:
        tr = self.traj
        k = int(np.clip(np.searchsorted(tr["t"], time_s - 1e-9), 0, len(tr["t"]) - 1))
        p_usv, p_hrov = tr["p_usv"], tr["p_hrov"]
        self.usv_trail.set_data(p_usv[: k + 1, 0], p_usv[: k + 1, 1])
        self.usv.set_data([p_usv[k, 0]], [p_usv[k, 1]])
        self.hrov_trail.set_data(p_hrov[: k + 1, 0], p_hrov[: k + 1, 1])
        self.hrov.set_data([p_hrov[k, 0]], [p_hrov[k, 1]])
        r_tet = tr.get("r_tether")
        radius = float(np.max(r_tet[k])) if r_tet is not None and r_tet.size else 0.0
        self.disc.set_center(p_usv[k, :2])
        self.disc.set_radius(max(radius, 0.0))
        for i, (dom, hull) in enumerate(zip(self.domains, self.hulls, strict=True)):
            angle = float(np.degrees(tr["psi_obs"][k, i]))
            for patch in (dom, hull):
                patch.set_center(tr["p_obs"][k, i, :2])
                patch.set_angle(angle)
        self.clock.set_text(f"t = {tr['t'][k]:.1f} s")


_KEYS = ("t", "p_usv", "p_hrov", "p_obs", "psi_obs", "obs_dims", "r_tether")


def encounter_frames(
    panels: Sequence[Panel],
    title: str = "",
    frame_step_s: float = FRAME_STEP_S,
) -> Iterator[np.ndarray]:
    """The frames of one or more runs of the same encounter, side by side.

    The figure (axes, ticks, legend, the faint full tracks) is drawn once; each frame
    restores that background and draws only the moving artists on it (blitting), so
    a frame costs a fraction of a full figure draw.

    Args:
        panels: (title, trajectory arrays) per panel; the first one's times set the
            frames (:func:`frame_steps`), the others are shown at the same times.
        title: the figure's title.
        frame_step_s: s of encounter between two frames.

    Yields:
        (H, W, 4) uint8 RGBA images at :data:`DPI`.
    """
    width, height = PANEL_SIZE
    fig = Figure(figsize=(width * len(panels), height), dpi=DPI, layout="constrained")
    canvas = FigureCanvasAgg(fig)
    axes = np.atleast_1d(fig.subplots(1, len(panels), sharex=True, sharey=True))
    x0, x1, y0, y1 = _extent(panels)
    drawn = []
    for ax, (name, traj) in zip(axes, panels, strict=True):
        drawn.append(_PanelArtists(ax, name, traj))
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("x [m]", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("y [m]", fontsize=8)
    axes[0].legend(fontsize=7, loc="lower right")
    if title:
        fig.suptitle(title, fontsize=10)
    t = np.asarray(panels[0][1]["t"])
    times = t[frame_steps(t, frame_step_s)]
    for panel in drawn:
        panel.show(float(times[-1]))  # the widest labels, for the layout
    canvas.draw()
    fig.set_layout_engine("none")  # lay out once, not at every frame
    canvas.draw()  # the background: every artist but the moving ones
    background = canvas.copy_from_bbox(fig.bbox)
    for time_s in times:
        canvas.restore_region(background)
        for panel in drawn:
            panel.show(float(time_s))
            for artist in panel.moving:
                panel.ax.draw_artist(artist)
        yield np.array(canvas.buffer_rgba())


def animation_bytes(
    panels: Sequence[Panel],
    fmt: str = "gif",
    title: str = "",
    frame_step_s: float = FRAME_STEP_S,
) -> bytes:
    """The encoded file of :func:`encounter_frames` (``gif`` or ``mp4``, at
    :data:`FPS` frames per second)."""
    frames = encounter_frames(panels, title, frame_step_s)
    if fmt == "gif":
        from PIL import Image

        images = [Image.fromarray(frame) for frame in frames]
        buf = io.BytesIO()
        images[0].save(
            buf,
            format="GIF",
            save_all=True,
            append_images=images[1:],
            duration=int(1000 / FPS),
            loop=0,
        )
        return buf.getvalue()
    return _mp4_bytes(list(frames))


def _mp4_bytes(frames: list[np.ndarray]) -> bytes:
    """Raw RGBA frames encoded by ffmpeg (H.264, even frame sides)."""
    h, w = frames[0].shape[:2]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "animation.mp4"
        cmd = [
            rcParams["animation.ffmpeg_path"],
            "-loglevel", "error",
            "-f", "rawvideo", "-pix_fmt", "rgba", "-s", f"{w}x{h}",
            "-r", str(FPS), "-i", "-",
            "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2",
            "-vcodec", "libx264", "-pix_fmt", "yuv420p", str(path),
        ]  # fmt: skip
        data = b"".join(frame.tobytes() for frame in frames)
        subprocess.run(cmd, input=data, check=True, capture_output=True)
        return path.read_bytes()
