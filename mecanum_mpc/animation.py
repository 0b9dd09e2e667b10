"""An animation of a closed-loop run, seen from above (``mecanum-mpc run --animate FILE.gif``).

The robot moves along its true path beside the reference (a grey outline at the reference
pose, anchored at the robot's true start as the drift metrics are). At each wheel an arrow
shows the contact force the drive torques demand: along the roller axis (the only direction a
free roller can push, DESIGN.md), its length and colour the friction effort |F|/(μN) against the
limit 1 (the peak within the interval, signed as at its end). A wheel slipping faster than the
metrics' threshold is ringed in red. A side panel shows the three efforts as bars against the
limit, and the time.

``.gif`` is written with Pillow (installed with matplotlib), drawing the static part once and
blitting the moving artists, as fast as a frame can be; ``.mp4`` with matplotlib's ffmpeg
writer (if ffmpeg is on the PATH). No pyplot state is used, so it runs headless.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
from matplotlib import animation, colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from numpy.typing import NDArray

from mecanum_mpc.closed_loop import ClosedLoopLog
from mecanum_mpc.kinematics import body_to_world, roller_axes, rolling_directions, wheel_positions
from mecanum_mpc.metrics import DEFAULT_SLIP_THRESHOLD_M_S, anchored_reference_pose
from mecanum_mpc.params import PlatformParams
from mecanum_mpc.platform import Platform

WRITERS = {".gif": "pillow", ".mp4": "ffmpeg"}
"""File suffix -> matplotlib animation writer."""

EFFORT_CMAP = "RdYlGn_r"  # green: little traction used; yellow: near the limit; red: beyond
EFFORT_NORM = Normalize(vmin=0.0, vmax=1.3)
DPI = 80  # 800 x 480 pixels
ARROW_M_PER_EFFORT = 0.25  # arrow length [m] at friction effort 1 (the platform radius ≈ 0.23 m)


def check_writer(path: str | Path) -> str:
    """The writer ``path``'s suffix needs; ``ValueError`` if the suffix is unknown or its
    writer is not installed (so a caller can fail before the simulation, not after)."""
    suffix = Path(path).suffix.lower()
    if suffix not in WRITERS:
        raise ValueError(
            f"--animate {path}: unknown format {suffix or '(none)'!r}; use .gif or .mp4"
        )
    writer = WRITERS[suffix]
    if not animation.writers.is_available(writer):
        raise ValueError(f"--animate {path}: the {writer} writer is not available; use .gif")
    return writer


def frame_indices(n_steps: int, dt_s: float, fps: float, max_frames: int) -> NDArray[np.int_]:
    """Log rows shown as frames: every ``round(1/(fps·dt))``-th step (real time at ``fps``),
    thinned further to at most ``max_frames``; the last row is always included."""
    if n_steps < 1:
        raise ValueError("the log has no steps to animate")
    if not (fps > 0 and max_frames >= 2):
        raise ValueError(f"fps must be > 0 and max_frames >= 2, got {fps!r}, {max_frames!r}")
    stride = max(1, round(1.0 / (fps * dt_s)), int(np.ceil(n_steps / (max_frames - 1))))
    rows = np.arange(0, n_steps, stride)
    return rows if rows[-1] == n_steps - 1 else np.append(rows, n_steps - 1)


def _outline(params: PlatformParams) -> NDArray[np.float64]:
    """Closed body outline through the wheels in angular order, shape (n + 1, 2) [m], body
    frame."""
    p = wheel_positions(params)
    p = p[np.argsort(np.arctan2(p[:, 1], p[:, 0]))]
    return np.vstack([p, p[:1]])


def _wheel_radii(params: PlatformParams | Platform) -> NDArray[np.float64]:
    """R_i, shape (n,) [m]: the paper's one radius, or each wheel's own."""
    if isinstance(params, Platform):
        return np.array([w.wheel_radius_m for w in params.wheels])
    return np.full(3, params.wheel_radius_m)


def _reach(params: PlatformParams | Platform) -> float:
    """The farthest wheel from the centre [m]: L for the paper's robot."""
    if isinstance(params, Platform):
        return float(np.max(np.hypot(*wheel_positions(params).T)))
    return params.platform_radius_m


def animate_run(
    log: ClosedLoopLog,
    params: PlatformParams,
    path: str | Path,
    *,
    fps: float = 25.0,
    max_frames: int = 400,
    slip_threshold_m_s: float = DEFAULT_SLIP_THRESHOLD_M_S,
    progress: bool | Callable[[int, int], None] = False,
) -> Path:
    """Write the run as an animation; returns the path written.

    Parameters
    ----------
    log : the run
    params : the plant's parameters (wheel geometry)
    path : ``.gif`` (Pillow) or ``.mp4`` (ffmpeg)
    fps : frames per second wanted; the animation plays in real time, with fewer frames per
        second when ``max_frames`` thins it
    max_frames : upper bound on the number of frames
    slip_threshold_m_s : a wheel whose slip peak exceeds this is marked [m/s]
    progress : True for a progress bar/lines on stderr, or a callable(frame, n_frames)
    """
    writer = check_writer(path)
    rows = frame_indices(log.n_steps, log.dt_s, fps, max_frames)
    stride = int(rows[1] - rows[0]) if rows.size > 1 else 1
    real_time_fps = 1.0 / (stride * log.dt_s)  # each frame lasts as long as the steps it skips
    fig, update = _figure(log, params, slip_threshold_m_s)
    update(int(rows[-1]))  # lay the figure out once, with the widest labels, then freeze it:
    fig.draw_without_rendering()  # the constrained layout would cost most of every frame
    fig.set_layout_engine("none")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    callback = _progress_callback(progress, path)
    try:
        if writer == "pillow":
            _save_gif_blitted(fig, update, rows, path, real_time_fps, callback)
        else:
            anim = animation.FuncAnimation(fig, update, frames=rows, blit=False, repeat=False)
            anim.save(path, writer=writer, fps=real_time_fps, dpi=DPI, progress_callback=callback)
    finally:
        close = getattr(callback, "close", None)
        if close is not None:
            close()
    return path


def _save_gif_blitted(fig, update, rows, path: Path, fps: float, callback) -> None:
    """Draw the static part of the figure once and only the moving artists per frame (a full
    redraw costs ~0.3 s a frame on a small machine, the blit a few ms); Pillow writes the GIF,
    as matplotlib's PillowWriter does."""
    from PIL import Image

    fig.set_dpi(DPI)
    canvas = fig.canvas
    moving = update(int(rows[0]))
    for artist in moving:
        artist.set_animated(True)
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    frames = []
    for n, k in enumerate(rows):
        canvas.restore_region(background)
        for artist in update(int(k)):
            artist.axes.draw_artist(artist)
        frames.append(Image.fromarray(np.asarray(canvas.buffer_rgba())).convert("RGB"))
        if callback is not None:
            callback(n, len(rows))
    frames[0].save(
        path, save_all=True, append_images=frames[1:], duration=round(1000.0 / fps), loop=0
    )


def _progress_callback(progress: bool | Callable[[int, int], None], path: Path):
    if callable(progress):
        return progress
    if not progress:
        return None
    from mecanum_mpc.progress import Progress

    bar = Progress(f"animation {path.name}")

    def callback(frame: int, n_frames: int) -> None:
        bar.fraction((frame + 1) / max(n_frames, 1))

    callback.close = bar.close  # type: ignore[attr-defined]
    return callback


def _figure(log: ClosedLoopLog, params: PlatformParams, slip_threshold_m_s: float):
    """The figure and its per-frame update function."""
    fig = Figure(figsize=(10.0, 6.0), layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(1, 2, width_ratios=(3.2, 1.0))
    ax = fig.add_subplot(grid[0, 0])
    ax_bar = fig.add_subplot(grid[0, 1])
    pose, ref = log.true_pose, anchored_reference_pose(log)
    outline, wheels = _outline(params), wheel_positions(params)
    n = wheels.shape[0]
    half_wheel = _wheel_radii(params)[:, None] * rolling_directions(params)  # (n, 2) half a tyre
    axes_r = roller_axes(params)

    reach = _reach(params)
    margin = reach + ARROW_M_PER_EFFORT
    both = np.vstack([pose[:, :2], ref[:, :2]])
    lo, hi = both.min(axis=0) - margin, both.max(axis=0) + margin
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    ax.set_xlabel("world X [m]")
    ax.set_ylabel("world Y [m]")
    ax.plot(ref[:, 0], ref[:, 1], color="0.55", ls="--", lw=1.0, label="reference path")
    (trail,) = ax.plot([], [], color="tab:blue", lw=1.5, label="robot path")
    (ghost,) = ax.plot([], [], color="0.55", ls="--", lw=1.0)
    (body,) = ax.plot([], [], color="k", lw=1.8)
    (nose,) = ax.plot([], [], color="k", lw=1.2)
    tyres = [ax.plot([], [], color="0.2", lw=5.0, solid_capstyle="butt")[0] for _ in range(n)]
    arrows = ax.quiver(
        np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n),
        cmap=EFFORT_CMAP, norm=EFFORT_NORM, angles="xy", scale_units="xy", scale=1.0,
        width=0.006, zorder=5,
    )  # fmt: skip
    rings = ax.scatter(
        np.zeros(n), np.zeros(n), s=np.zeros(n), facecolors="none", edgecolors="red",
        linewidths=2.0, zorder=6,
    )  # fmt: skip
    ax.plot([], [], "o", mfc="none", mec="red", mew=2.0, label="wheel slipping")
    ax.plot([], [], "--", color="0.55", lw=1.0, label="robot at the reference pose")
    clock = ax.text(0.02, 0.97, "", transform=ax.transAxes, va="top", fontsize=11)
    ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), ncols=2, fontsize="small", frameon=False)
    fig.suptitle(
        f"{log.controller_name} on {log.scenario or 'reference'}: arrows are the contact forces "
        f"the wheels ask for (length, colour: F/(μN)); slip > {1e3 * slip_threshold_m_s:g} mm/s "
        "ringed",
        fontsize="medium",
    )

    cmap = colormaps[EFFORT_CMAP]
    slots = np.arange(1, n + 1)
    bars = ax_bar.bar(slots, np.zeros(n), color="0.7", edgecolor="k")
    ax_bar.axhline(1.0, color="tab:red", ls="--", lw=1.0, label="limit 1 (above: slip)")
    peak_effort = float(np.max(np.abs(log.demanded_friction_effort_peak)))
    ax_bar.set_ylim(0.0, max(1.3, 1.05 * peak_effort))
    ax_bar.set_xticks(slots, [f"wheel {i}" for i in slots])
    ax_bar.set_ylabel("friction effort F/(μN), peak in the interval [-]")
    ax_bar.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), fontsize="small", frameon=False)
    fig.colorbar(arrows, ax=ax_bar, location="bottom", label="arrow colour: F/(μN)", shrink=0.9)

    effort_end = log.demanded_friction_effort_end
    effort_peak = np.abs(log.demanded_friction_effort_peak)
    slipping = np.abs(log.slip_velocity_peak) > slip_threshold_m_s

    def to_world(k: int, points: NDArray) -> NDArray:
        return (
            body_to_world(pose[k, 2], np.column_stack([points, np.zeros(len(points))]))[:, :2]
            + pose[k, :2]
        )

    def update(k: int) -> list:
        trail.set_data(pose[: k + 1, 0], pose[: k + 1, 1])
        g = body_to_world(ref[k, 2], np.column_stack([outline, np.zeros(len(outline))]))[:, :2]
        g += ref[k, :2]
        ghost.set_data(g[:, 0], g[:, 1])
        b = to_world(k, outline)
        body.set_data(b[:, 0], b[:, 1])
        tip = to_world(k, np.array([[0.0, 0.0], [reach, 0.0]]))
        nose.set_data(tip[:, 0], tip[:, 1])
        centres = to_world(k, wheels)
        for i, tyre in enumerate(tyres):
            ends = to_world(k, np.vstack([wheels[i] - half_wheel[i], wheels[i] + half_wheel[i]]))
            tyre.set_data(ends[:, 0], ends[:, 1])
        # Length: the peak within the interval (what the bars and colours show); direction:
        # the sign at its end (the log keeps the peak's magnitude only).
        sign = np.where(effort_end[k] < 0.0, -1.0, 1.0)
        force = ARROW_M_PER_EFFORT * (sign * effort_peak[k])[:, None] * axes_r  # body frame
        world = body_to_world(pose[k, 2], np.column_stack([force, np.zeros(n)]))[:, :2]
        arrows.set_offsets(centres)
        arrows.set_UVC(world[:, 0], world[:, 1], effort_peak[k])
        rings.set_offsets(centres)
        rings.set_sizes(np.where(slipping[k], 260.0, 0.0))
        for i, bar in enumerate(bars):
            bar.set_height(effort_peak[k, i])
            bar.set_facecolor(cmap(EFFORT_NORM(effort_peak[k, i])))
            bar.set_hatch("//" if slipping[k, i] else "")
        clock.set_text(f"t = {log.time_s[k]:.2f} s")
        return [trail, ghost, body, nose, *tyres, arrows, rings, *bars, clock]

    return fig, update
