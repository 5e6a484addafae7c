"""Motion as motion: frames written as GIF or MP4, rollouts growing over time, the arm moving.

Render, then write: ``rollout_frames`` and ``arm_frames`` draw (F, H, W, 3) uint8 frames with
``matplotlib.figure.Figure`` on the Agg canvas (no pyplot state, no display), from arrays
only (no arm model, no JAX); ``write_animation(path, frames, fps)`` encodes them by the file's
extension — ``.gif`` through imageio's Pillow plugin, ``.mp4`` (H.264, yuv420p) through the
ffmpeg binary that the imageio-ffmpeg wheel ships — into a temporary file renamed into place
(``vger_jax.storage.atomic_output_path``). ``save_*`` functions do both.

GIF is lossless up to its 256-colour palette, and Pillow merges identical consecutive frames
(their durations add up), so a GIF of a motion that stops has fewer frames than were drawn.
MP4 needs even sides: frames are padded by one edge pixel where a side is odd.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vger_jax.storage import atomic_output_path

FORMATS = (".gif", ".mp4")
DEFAULT_FPS = 12
DEFAULT_SIZE = (480, 480)  # (width, height) pixels of a drawn frame
MP4_QUALITY = 7  # imageio-ffmpeg's 0-10 scale (10: best); 7 keeps thin lines sharp at small size

SUCCESS_COLOR = "#28aa46"
FAILURE_COLOR = "#dc3228"
GOAL_COLOR = "#fabe14"
CLOUD_COLOR = "#8c8c8c"


# --------------------------------------------------------------------------- writing


def _as_frames(frames: Any) -> np.ndarray:
    frames = np.asarray(getattr(frames, "frames", frames))  # a host Video, or its frames
    if frames.ndim == 3:
        frames = frames[..., None]
    if frames.ndim != 4 or frames.shape[-1] not in (1, 3, 4) or len(frames) == 0:
        raise ValueError(f"frames must have shape (N, H, W, 3) with N >= 1, got {frames.shape}")
    if frames.dtype != np.uint8:
        if not np.issubdtype(frames.dtype, np.floating):
            raise ValueError(f"frames must be uint8, or floats in [0, 1]; got {frames.dtype}")
        frames = (np.clip(np.nan_to_num(frames), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    if frames.shape[-1] == 1:
        frames = np.repeat(frames, 3, axis=-1)
    return np.ascontiguousarray(frames[..., :3])


def write_animation(path: str | os.PathLike, frames: Any, *, fps: float = DEFAULT_FPS, loop: bool = True) -> Path:
    """Writes frames (N, H, W, 3) uint8 (or floats in [0, 1], or a ``Video``) to ``path``:
    ``.gif`` or ``.mp4`` by its extension. fps: frames per second (> 0). loop: a GIF repeats.
    The file appears complete or not at all. Returns the path."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise ValueError(f"{path}: an animation is written as {' or '.join(FORMATS)}, not {suffix or 'no extension'!r}")
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be finite and > 0, got {fps}")
    frames = _as_frames(frames)
    with atomic_output_path(path) as tmp:
        if suffix == ".gif":
            import imageio.v3 as iio

            # GIF durations are whole hundredths of a second.
            duration = max(20, int(round(100.0 / fps)) * 10)
            iio.imwrite(tmp, frames, extension=".gif", duration=duration, loop=0 if loop else 1)
        else:
            _write_mp4(tmp, frames, fps)
    return path


def _write_mp4(path: Path, frames: np.ndarray, fps: float) -> None:
    import imageio

    pad_h, pad_w = frames.shape[1] % 2, frames.shape[2] % 2
    if pad_h or pad_w:
        frames = np.pad(frames, ((0, 0), (0, pad_h), (0, pad_w), (0, 0)), mode="edge")
    try:
        writer = imageio.get_writer(
            path,
            format="FFMPEG",
            mode="I",
            fps=float(fps),
            codec="libx264",
            pixelformat="yuv420p",
            macro_block_size=1,
            quality=MP4_QUALITY,
            ffmpeg_log_level="error",
        )
    except (ImportError, RuntimeError) as err:  # no imageio-ffmpeg (its wheel ships the binary)
        raise RuntimeError(f"{path.name}: MP4 needs imageio-ffmpeg (pip install imageio-ffmpeg): {err}") from err
    try:
        for frame in frames:
            writer.append_data(frame)
    finally:
        writer.close()


def read_animation(path: str | os.PathLike) -> np.ndarray:
    """The frames (N, H, W, 3) uint8 of a GIF or MP4 (for tests and checks)."""
    path = Path(path)
    if path.suffix.lower() == ".gif":
        import imageio.v3 as iio

        frames = np.asarray(iio.imread(path, index=None))
        return frames[..., :3] if frames.ndim == 4 else frames[None, ..., :3]
    import imageio

    reader = imageio.get_reader(path, format="FFMPEG")
    try:
        return np.stack([np.asarray(f)[..., :3] for f in reader])  # pyright: ignore[reportGeneralTypeIssues]  (a reader iterates its frames)
    finally:
        reader.close()


def frame_indices(n_times: int, n_frames: int) -> np.ndarray:
    """(F,) distinct time indices from 0 to n_times − 1, evenly spread, F = min(n_frames, n_times)."""
    if n_times < 1 or n_frames < 1:
        raise ValueError(f"need n_times >= 1 and n_frames >= 1, got {n_times} and {n_frames}")
    return np.unique(np.round(np.linspace(0, n_times - 1, min(n_frames, n_times))).astype(np.int64))


# --------------------------------------------------------------------------- drawing


def _figure(size: tuple[int, int], dpi: int = 100) -> tuple[Any, Any]:  # (Figure, Axes3D): the stubs know no 3-D axes
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    width, height = size
    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.0, 0.0, 1.0, 0.93), projection="3d")
    return fig, ax


def _grab(fig) -> np.ndarray:
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


def _box(ax, chunks: Sequence[np.ndarray | None], pad: float = 0.05) -> float:
    every = np.concatenate([np.asarray(c, np.float64).reshape(-1, 3) for c in chunks if c is not None and np.size(c)])
    every = every[np.all(np.isfinite(every), axis=1)]
    lo, hi = every.min(0), every.max(0)
    centre, half = (lo + hi) / 2.0, max(float(np.max(hi - lo)) / 2.0, 1e-6) * (1.0 + pad)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1.0, 1.0, 1.0))
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")
    return 2.0 * half


def _context_points(ax, points, limit: int = 4000, color: str = CLOUD_COLOR) -> None:
    if points is None or not len(points):
        return
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    if len(pts) > limit:
        pts = pts[np.random.default_rng(0).choice(len(pts), limit, replace=False)]
    ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], s=1.0, c=color, alpha=0.25, depthshade=False, linewidths=0)


def rollout_frames(
    trajectories: np.ndarray,
    *,
    goal=None,
    success=None,
    points=None,
    n_frames: int = 60,
    size: tuple[int, int] = DEFAULT_SIZE,
    title: str = "",
    elev: float = 25.0,
    azim: float = -60.0,
    dt: float | None = None,
) -> np.ndarray:
    """Frames (F, H, W, 3) uint8 of rollouts growing over time.

    trajectories: (B, T+1, 3) (or (T+1, 3)); goal: (3,) drawn as a star; success: (B,) bool
    colours each path (green: reached without collision, red: not; None: one colour per
    path); points: (N, 3) context (the cloud), drawn faintly. Frame k shows every path up to
    time index t_k (``frame_indices``) and a dot at its current position. dt: time units per
    step, for the clock in the title. size: (width, height) pixels.
    """
    traj = np.asarray(trajectories, np.float64)
    if traj.ndim == 2:
        traj = traj[None]
    if traj.ndim != 3 or traj.shape[-1] != 3 or traj.shape[1] < 1:
        raise ValueError(f"trajectories must have shape (B, T+1, 3), got {np.shape(trajectories)}")
    if success is not None:
        success = np.asarray(success, bool).reshape(-1)
        if success.shape != (len(traj),):
            raise ValueError(f"success must have one value per trajectory ({len(traj)}), got {success.shape}")
        colors = [SUCCESS_COLOR if s else FAILURE_COLOR for s in success]
    else:
        from matplotlib import colormaps

        cmap = colormaps["tab10"]
        colors = [cmap(i % 10) for i in range(len(traj))]
    fig, ax = _figure(size)
    ax.view_init(elev=elev, azim=azim)
    _box(ax, [traj, None if goal is None else np.asarray(goal)[None], points])
    _context_points(ax, points)
    if goal is not None:
        g = np.asarray(goal, np.float64).reshape(3)
        ax.scatter([g[0]], [g[1]], [g[2]], marker="*", s=180, c=GOAL_COLOR, edgecolors="k", depthshade=False)
    lines = [ax.plot([], [], [], color=c, lw=1.4)[0] for c in colors]
    heads = ax.scatter(traj[:, 0, 0], traj[:, 0, 1], traj[:, 0, 2], s=14, c=colors, depthshade=False)
    text = fig.text(0.02, 0.96, "", fontsize=9, va="center")
    out = []
    for t in frame_indices(traj.shape[1], n_frames):
        for line, path in zip(lines, traj):
            line.set_data_3d(path[: t + 1, 0], path[: t + 1, 1], path[: t + 1, 2])
        heads._offsets3d = (traj[:, t, 0], traj[:, t, 1], traj[:, t, 2])
        clock = f"t = {t * dt:.2f}" if dt is not None else f"step {t}/{traj.shape[1] - 1}"
        text.set_text(f"{title}  {clock}" if title else clock)
        out.append(_grab(fig))
    return np.stack(out)


def arm_frames(
    centres: np.ndarray,
    radii: np.ndarray,
    clearance: np.ndarray,
    *,
    segments: np.ndarray | None = None,
    segment_radii: np.ndarray | None = None,
    ee_path: np.ndarray | None = None,
    goal=None,
    points=None,
    n_frames: int = 60,
    size: tuple[int, int] = DEFAULT_SIZE,
    title: str = "",
    vmax: float | None = None,
    elev: float = 20.0,
    azim: float = -50.0,
    dt: float | None = None,
) -> np.ndarray:
    """Frames (F, H, W, 3) uint8 of the arm moving, its link spheres coloured by clearance.

    centres: (T, S, 3) link-sphere centres (m); radii: (S,) m; clearance: (T, S) each
    sphere's clearance (m; surface distance minus radius; below 0 is a collision), coloured
    red (<= 0) through yellow to green (>= vmax, default the largest clearance, at least
    1 cm). segments: (T, C, 2, 3) capsule axes (end points) drawn as thick grey lines of
    ``segment_radii`` (C,) (default 2 cm); ee_path: (T, 3) the end effector's trace so far;
    goal: (3,); points: (N, 3) obstacle context. Sphere and line sizes are in screen units,
    scaled to the box, so they are to scale only roughly.
    """
    from matplotlib import colormaps
    from matplotlib.colors import Normalize

    centres = np.asarray(centres, np.float64)
    if centres.ndim != 3 or centres.shape[-1] != 3:
        raise ValueError(f"centres must have shape (T, S, 3), got {centres.shape}")
    n_t, n_s = centres.shape[:2]
    radii = np.broadcast_to(np.asarray(radii, np.float64), (n_s,))
    clearance = np.asarray(clearance, np.float64)
    if clearance.shape != (n_t, n_s):
        raise ValueError(f"clearance must have shape (T, S) = ({n_t}, {n_s}), got {clearance.shape}")
    if segments is not None:
        segments = np.asarray(segments, np.float64)
        if segments.ndim != 4 or segments.shape[0] != n_t or segments.shape[2:] != (2, 3):
            raise ValueError(f"segments must have shape (T, C, 2, 3) with T = {n_t}, got {segments.shape}")
        segment_radii = np.broadcast_to(
            np.asarray(0.02 if segment_radii is None else segment_radii, np.float64), (segments.shape[1],)
        )
    if ee_path is not None:
        ee_path = np.asarray(ee_path, np.float64)
        if ee_path.shape != (n_t, 3):
            raise ValueError(f"ee_path must have shape (T, 3) = ({n_t}, 3), got {ee_path.shape}")
    finite = clearance[np.isfinite(clearance)]
    top = vmax if vmax is not None else max(float(finite.max()) if finite.size else 0.0, 0.01)
    norm, cmap = Normalize(0.0, top), colormaps["RdYlGn"]

    fig, ax = _figure(size)
    ax.view_init(elev=elev, azim=azim)
    span = _box(
        ax,
        [
            centres,
            None if segments is None else segments,
            ee_path,
            None if goal is None else np.asarray(goal)[None],
            points,
        ],
    )
    _context_points(ax, points)
    if goal is not None:
        g = np.asarray(goal, np.float64).reshape(3)
        ax.scatter([g[0]], [g[1]], [g[2]], marker="*", s=180, c=GOAL_COLOR, edgecolors="k", depthshade=False)
    width_points = size[0] * 0.72  # the 3-D box fills about this share of the frame's width
    sizes = (2.0 * radii / span * width_points) ** 2
    spheres = ax.scatter(
        centres[0, :, 0],
        centres[0, :, 1],
        centres[0, :, 2],
        s=sizes,
        c=cmap(norm(clearance[0])),
        alpha=0.85,
        edgecolors="k",
        linewidths=0.3,
        depthshade=False,
    )
    capsules = []
    if segments is not None:
        widths = np.maximum(2.0 * segment_radii / span * width_points, 1.0)  # pyright: ignore[reportOperatorIssue]  (segment_radii comes with segments)
        capsules = [ax.plot([], [], [], color="#9a9aa6", lw=w, solid_capstyle="round", alpha=0.6)[0] for w in widths]
    trace = ax.plot([], [], [], color="#1e5ae6", lw=1.2)[0] if ee_path is not None else None
    from matplotlib.cm import ScalarMappable

    bar = fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=ax, shrink=0.5, pad=0.02, fraction=0.04)
    bar.set_label("sphere clearance (m)")
    text = fig.text(0.02, 0.96, "", fontsize=9, va="center")
    out = []
    for t in frame_indices(n_t, n_frames):
        spheres._offsets3d = (centres[t, :, 0], centres[t, :, 1], centres[t, :, 2])
        spheres.set_facecolors(cmap(norm(np.nan_to_num(clearance[t], nan=0.0))))
        for line, (a, b) in zip(capsules, segments[t] if segments is not None else []):
            line.set_data_3d([a[0], b[0]], [a[1], b[1]], [a[2], b[2]])
        if trace is not None:
            trace.set_data_3d(ee_path[: t + 1, 0], ee_path[: t + 1, 1], ee_path[: t + 1, 2])  # pyright: ignore[reportOptionalSubscript]  (trace exists only with an ee_path)
        clock = f"t = {t * dt:.2f} s" if dt is not None else f"step {t}/{n_t - 1}"
        low = np.nanmin(clearance[t])
        text.set_text(
            f"{title}  {clock}  min clearance {low * 100:.1f} cm"
            if title
            else f"{clock}  min clearance {low * 100:.1f} cm"
        )
        out.append(_grab(fig))
    return np.stack(out)


# --------------------------------------------------------------------------- render + write


def save_video_animation(path: str | os.PathLike, video: Any, *, fps: float = DEFAULT_FPS) -> Path:
    """The generated video (a ``Video`` or its frames (N, H, W, 3) uint8) as a GIF or MP4."""
    return write_animation(path, video, fps=fps)


def save_rollout_animation(
    path: str | os.PathLike, trajectories: np.ndarray, *, fps: float = DEFAULT_FPS, **kwargs
) -> Path:
    """``rollout_frames(trajectories, **kwargs)`` written to ``path`` (.gif or .mp4)."""
    return write_animation(path, rollout_frames(trajectories, **kwargs), fps=fps)


def save_arm_animation(
    path: str | os.PathLike,
    centres: np.ndarray,
    radii: np.ndarray,
    clearance: np.ndarray,
    *,
    fps: float = DEFAULT_FPS,
    **kwargs,
) -> Path:
    """``arm_frames(centres, radii, clearance, **kwargs)`` written to ``path`` (.gif or .mp4)."""
    return write_animation(path, arm_frames(centres, radii, clearance, **kwargs), fps=fps)
