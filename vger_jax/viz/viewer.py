"""``vger view``: an interactive 3D page (viser) of a run folder or of one stage's folder.

It shows what it finds and says what it did not: the fused cloud and the single-view baseline
cloud (toggles), the UDF as an iso-surface (open3d's flying-edges marching cubes over a grid
of UDF values, level on a slider) and as a slice plane coloured by distance (axis and position
on sliders), the policy's rollouts (green: reached the goal without touching the surface, red:
did not) with start and goal markers, and the arm's link spheres, the capsules between
consecutive spheres and the end-effector path on a time slider with a play/pause button.

``load_view_data`` only reads files (no server), ``serve_viewer`` starts the page and returns
at once; ``vger_jax.commands.view.view_command`` serves until Ctrl-C. viser, JAX and open3d are imported inside the
functions that need them, so ``import vger_jax`` stays light.
"""

from __future__ import annotations

import dataclasses
import json
import math
import threading
import time
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from vger_jax import layout
from vger_jax._deprecated import forward
from vger_jax.policy.evaluation import DEFAULT_ROBOT_RADIUS

# Display settings (not numerics): the page stays responsive with these many primitives.
MAX_CLOUD_POINTS = 300_000  # points sent to the browser per cloud (uniform random subsample above)
MAX_SEGMENTS = 150_000  # rollout line segments sent to the browser (trajectories strided in time above)
GRID_RESOLUTION = 64  # UDF samples along the longest side of the box, for the iso-surface
SLICE_RESOLUTION = 160  # UDF samples along the longer side of a slice image
BOX_PAD = 0.08  # the viewed box: the content's bounding box grown by this share of its largest side

SUCCESS_COLOR = (40, 170, 70)
FAILURE_COLOR = (220, 50, 40)
GOAL_COLOR = (250, 190, 20)
DEFAULT_CLOUD_COLORS = {
    "fused cloud": (70, 110, 220),
    "single-view cloud": (230, 120, 30),
    "UDF training points": (120, 120, 120),
}
SURFACE_COLOR = (150, 200, 240)
EE_COLOR = (30, 90, 230)
COMPARE_COLOR = (240, 140, 20)
SPHERE_COLOR = (200, 200, 210)
PLAY_FPS = 10.0  # time steps per second while the time slider plays

# Where each part lives: in a run folder (first) or in a bare stage folder passed on its own.
CLOUD_FILES = (f"{layout.CLOUD_DIR}/{layout.CLOUD_FILE}", layout.CLOUD_FILE)
SINGLE_VIEW_FILES = (f"{layout.SINGLE_VIEW_DIR}/{layout.CLOUD_FILE}",)
UDF_DIRS = (layout.UDF_DIR, ".")
ROLLOUT_DIRS = (layout.ROLLOUT_DIR, ".")
ARM_DIRS = (layout.ARM_DIR, ".")


class NothingToViewError(ValueError):
    """A folder holding none of the parts the viewer can show."""


@dataclasses.dataclass(frozen=True)
class CloudView:
    points: np.ndarray  # (N, 3) float32, scene units
    colors: np.ndarray | None  # (N, 3) uint8 or None
    source: Path


@dataclasses.dataclass(frozen=True)
class RolloutView:
    trajectories: np.ndarray  # (B, T+1, 3)
    starts: np.ndarray  # (B, 3)
    goal: np.ndarray  # (3,)
    reached_step: np.ndarray  # (B,) int, -1 where the goal was not reached
    min_distance: np.ndarray  # (B,) minimum field value along each trajectory
    success: np.ndarray  # (B,) bool: reached and min_distance >= robot_radius
    robot_radius: float
    source: Path


@dataclasses.dataclass(frozen=True)
class ArmView:
    sphere_paths: np.ndarray  # (B, T+1, S, 3) link sphere centres, m
    sphere_radius: np.ndarray | None  # (S,) m, from the arm model named in arm_metrics.json
    ee_path: np.ndarray  # (B, T+1, 3)
    goal: np.ndarray  # (3,)
    dt: float
    mode: str  # avoidance mode of the main run
    model: str | None
    compare_ee_path: np.ndarray | None  # (B, T+1, 3) of the other avoidance mode, when compared
    compare_mode: str | None
    source: Path


@dataclasses.dataclass(frozen=True)
class ViewData:
    """Everything the page shows, read from ``root``. Missing parts are None / absent."""

    root: Path
    synthetic: bool | None  # manifest.json (or the fit's metrics.json) "synthetic"; None: not recorded
    synthetic_note: str | None  # what is synthetic about it, as the run recorded it
    manifest: dict | None
    clouds: dict[str, CloudView]  # "fused cloud", "single-view cloud", "UDF training points"
    udf: Any  # a vger_jax.udf.UDF (callable on (..., 3) points) or None
    udf_dir: Path | None
    rollout: RolloutView | None
    arm: ArmView | None
    notes: tuple[str, ...]  # what is absent or was read from elsewhere, for the page

    def parts(self) -> list[str]:
        """Names of the parts present, in display order."""
        names = list(self.clouds)
        names += ["UDF"] if self.udf is not None else []
        names += ["rollouts"] if self.rollout is not None else []
        names += ["arm"] if self.arm is not None else []
        return names

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) (3,) of every point shown, grown by BOX_PAD; the UDF's normalisation box
        when the UDF is all there is."""
        chunks = [c.points for c in self.clouds.values()]
        if self.rollout is not None:
            chunks += [self.rollout.trajectories.reshape(-1, 3), self.rollout.goal[None]]
        if self.arm is not None:
            chunks += [self.arm.sphere_paths.reshape(-1, 3), self.arm.ee_path.reshape(-1, 3), self.arm.goal[None]]
        chunks = [np.asarray(c, np.float64)[np.all(np.isfinite(c), axis=-1)] for c in chunks]
        chunks = [c for c in chunks if len(c)]
        if chunks:
            every = np.concatenate(chunks)
            lo, hi = every.min(0), every.max(0)
        elif self.udf is not None:
            center, scale = np.asarray(self.udf.center, np.float64), float(self.udf.scale)
            lo, hi = center - scale, center + scale
        else:
            raise NothingToViewError(f"{self.root}: nothing to view")
        pad = BOX_PAD * max(float(np.max(hi - lo)), 1e-6)
        return lo - pad, hi + pad

    def udf_box(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) (3,) where the UDF is drawn: ``bounds()`` cut to the box the fit taught
        it on (its normalisation box grown by the config's ``box_margin``); outside that box
        the network extrapolates."""
        lo, hi = self.bounds()
        center, scale = np.asarray(self.udf.center, np.float64), float(self.udf.scale)
        half = scale * float(getattr(self.udf.config, "box_margin", 1.0))
        cut_lo, cut_hi = np.maximum(lo, center - half), np.minimum(hi, center + half)
        return (cut_lo, cut_hi) if np.all(cut_hi > cut_lo) else (lo, hi)


def _first_file(root: Path, candidates) -> Path | None:
    for rel in candidates:
        if (root / rel).is_file():
            return root / rel
    return None


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{path}: corrupt JSON ({err})") from err


def _read_npz(path: Path, required: tuple[str, ...]) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: np.asarray(data[k]) for k in data.files}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as err:
        raise ValueError(f"{path}: not a readable .npz file ({err})") from err
    missing = [k for k in required if k not in arrays]
    if missing:
        raise ValueError(f"{path}: missing arrays {missing} (has {sorted(arrays)})")
    return arrays


def _udf_dir_from_metrics(metrics_path: Path) -> Path | None:
    """The ``udf_dir`` a rollout/arm command recorded, where it still exists: as recorded
    (absolute or relative to the working folder), else relative to the run folder above."""
    if not metrics_path.is_file():
        return None
    recorded = _read_json(metrics_path).get("udf_dir")
    if not recorded:
        return None
    for candidate in (Path(recorded), metrics_path.parent.parent / Path(recorded).name):
        if layout.FitFolder(candidate).udf_meta.is_file():
            return candidate
    return None


def _load_cloud(path: Path) -> CloudView:
    from vger_jax.cloud import load_cloud

    cloud = load_cloud(path)
    keep = np.all(np.isfinite(cloud.points), axis=1)
    colors = None if cloud.colors is None else cloud.colors[keep]
    return CloudView(points=cloud.points[keep], colors=colors, source=path)


def _load_rollout(directory: Path) -> RolloutView:
    folder = layout.RolloutFolder(directory)
    path = folder.trajectories
    a = _read_npz(path, ("trajectories", "starts", "goal", "reached_step", "min_distance"))
    traj = np.asarray(a["trajectories"], np.float64)
    if traj.ndim != 3 or traj.shape[-1] != 3:
        raise ValueError(f"{path}: trajectories must have shape (B, T+1, 3), got {traj.shape}")
    robot_radius = DEFAULT_ROBOT_RADIUS  # what every rollout judges by, when the run did not record its own
    if folder.metrics.is_file():
        robot_radius = float(_read_json(folder.metrics).get("robot_radius", robot_radius))
    reached = np.asarray(a["reached_step"]).astype(np.int64).reshape(-1)
    min_distance = np.asarray(a["min_distance"], np.float64).reshape(-1)
    if reached.shape != (len(traj),) or min_distance.shape != (len(traj),):
        raise ValueError(f"{path}: reached_step and min_distance must have one value per trajectory ({len(traj)})")
    return RolloutView(
        trajectories=traj,
        starts=np.asarray(a["starts"], np.float64).reshape(-1, 3),
        goal=np.asarray(a["goal"], np.float64).reshape(3),
        reached_step=reached,
        min_distance=min_distance,
        success=(reached >= 0) & (min_distance >= robot_radius),
        robot_radius=robot_radius,
        source=path,
    )


def _load_arm(directory: Path, notes: list[str]) -> ArmView:
    folder = layout.ArmFolder(directory)
    path = folder.trajectories
    a = _read_npz(path, ("sphere_paths", "ee_path", "goal", "dt"))
    spheres = np.asarray(a["sphere_paths"], np.float64)
    if spheres.ndim != 4 or spheres.shape[-1] != 3:
        raise ValueError(f"{path}: sphere_paths must have shape (B, T+1, S, 3), got {spheres.shape}")
    metrics = _read_json(folder.metrics) if folder.metrics.is_file() else {}
    model, radius = metrics.get("model"), None
    if model is not None:
        from vger_jax.arm.model import ArmModelError, load_arm

        try:
            radius = np.asarray(load_arm(model).sphere_radius, np.float64)
        except ArmModelError as err:
            notes.append(f"arm model {model!r} not found ({err}); link spheres drawn at a nominal size")
        if radius is not None and radius.shape != spheres.shape[2:3]:
            notes.append(
                f"arm model {model!r} has {radius.size} spheres, the file {spheres.shape[2]}; nominal size used"
            )
            radius = None
    else:
        notes.append(f"no {layout.ARM_METRICS_FILE} beside {path.name}: link spheres drawn at a nominal size")
    compare = a.get("compare_ee_path")
    return ArmView(
        sphere_paths=spheres,
        sphere_radius=radius,
        ee_path=np.asarray(a["ee_path"], np.float64),
        goal=np.asarray(a["goal"], np.float64).reshape(3),
        dt=float(a["dt"]),
        mode=str(a["mode"]) if "mode" in a else str(metrics.get("avoidance", "")),
        model=model,
        compare_ee_path=None if compare is None else np.asarray(compare, np.float64),
        compare_mode=str(a["compare_mode"]) if "compare_mode" in a else None,
        source=path,
    )


def load_view_data(path) -> ViewData:
    """Reads what ``path`` holds: a run folder (RUN_LAYOUT: cloud/, single_view/, udf/,
    rollout/, arm/, manifest.json; any subset) or a bare ``vger fit``, ``vger rollout`` or
    ``vger arm`` folder (or a folder with a cloud.ply). A bare rollout/arm folder brings in
    the UDF its metrics name when that folder still exists.

    Raises FileNotFoundError for a missing path, NothingToViewError (a ValueError) naming the
    folder when none of the parts is there, and the parts' own errors (CloudError,
    UDFFormatError, ValueError naming the file) for corrupt files.
    """
    root = Path(path)
    if not root.exists():
        raise FileNotFoundError(f"{root}: no such folder")
    if not root.is_dir():
        raise NothingToViewError(f"{root}: not a folder; give a run folder or a `vger fit`/`rollout`/`arm` folder")
    notes: list[str] = []
    run = layout.RunFolder(root)
    manifest = _read_json(run.manifest) if run.manifest.is_file() else None

    clouds: dict[str, CloudView] = {}
    for name, candidates in (("fused cloud", CLOUD_FILES), ("single-view cloud", SINGLE_VIEW_FILES)):
        file = _first_file(root, candidates)
        if file is not None:
            clouds[name] = _load_cloud(file)

    rollout_dir = next((root / d for d in ROLLOUT_DIRS if layout.RolloutFolder(root / d).trajectories.is_file()), None)
    arm_dir = next((root / d for d in ARM_DIRS if layout.ArmFolder(root / d).trajectories.is_file()), None)
    udf_dir = next((root / d for d in UDF_DIRS if layout.FitFolder(root / d).udf_meta.is_file()), None)
    if udf_dir is None:
        for stage_dir, metrics_name in ((rollout_dir, layout.ROLLOUT_METRICS_FILE), (arm_dir, layout.ARM_METRICS_FILE)):
            if stage_dir is not None and udf_dir is None:
                udf_dir = _udf_dir_from_metrics(stage_dir / metrics_name)
                if udf_dir is not None:
                    notes.append(f"UDF read from {udf_dir} (named in {metrics_name})")

    udf, synthetic = None, None if manifest is None else manifest.get("synthetic")
    synthetic_note = None if manifest is None else manifest.get("synthetic_note")
    if udf_dir is not None:
        from vger_jax.udf.model import load_udf_and_points

        udf, points = load_udf_and_points(udf_dir)
        if points is not None and len(points):
            clouds["UDF training points"] = CloudView(
                points=np.asarray(points, np.float32), colors=None, source=layout.FitFolder(udf_dir).points
            )
        fit_metrics = layout.FitFolder(udf_dir).metrics
        if synthetic is None and fit_metrics.is_file():
            recorded = _read_json(fit_metrics)
            synthetic, synthetic_note = recorded.get("synthetic"), recorded.get("note")

    rollout = _load_rollout(rollout_dir) if rollout_dir is not None else None
    arm = _load_arm(arm_dir, notes) if arm_dir is not None else None
    if not clouds and udf is None and rollout is None and arm is None:
        raise NothingToViewError(
            f"{root}: nothing to view: no cloud/cloud.ply, single_view/cloud.ply, udf/udf.json, "
            "rollout/trajectories.npz or arm/arm_trajectories.npz (nor a bare `vger fit`, `vger rollout` "
            "or `vger arm` folder)"
        )
    for label, present in (
        ("point cloud", "fused cloud" in clouds),
        ("single-view cloud", "single-view cloud" in clouds),
        ("UDF", udf is not None),
        ("rollouts", rollout is not None),
        ("arm", arm is not None),
    ):
        if not present:
            notes.append(f"no {label}")
    return ViewData(
        root=root,
        synthetic=synthetic,
        synthetic_note=synthetic_note if synthetic else None,
        manifest=manifest,
        clouds=clouds,
        udf=udf,
        udf_dir=udf_dir,
        rollout=rollout,
        arm=arm,
        notes=tuple(notes),
    )


# --- the UDF on grids (JAX) --------------------------------------------------------------


def _evaluate(field, points: np.ndarray, chunk: int = 32_768) -> np.ndarray:
    """field(points) for points (..., 3), in jitted chunks of one shape (one compile per
    chunk size)."""
    import jax.numpy as jnp

    evaluate = _jitted_field_call()
    flat = np.asarray(points, np.float32).reshape(-1, 3)
    out = np.empty(len(flat), np.float32)
    chunk = min(chunk, max(len(flat), 1))
    for start in range(0, len(flat), chunk):
        block = flat[start : start + chunk]
        padded = np.zeros((chunk, 3), np.float32)
        padded[: len(block)] = block
        out[start : start + len(block)] = np.asarray(evaluate(field, jnp.asarray(padded)))[: len(block)]
    return out.reshape(np.shape(points)[:-1])


_JIT: list = []


def _jitted_field_call():
    import jax

    if not _JIT:
        _JIT.append(jax.jit(lambda field, x: field(x)))
    return _JIT[0]


def grid_axes(lo, hi, resolution: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample coordinates along x, y, z with one spacing h = longest side / (resolution − 1),
    covering [lo, hi] (3,) (each axis rounded up to whole steps)."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    h = float(np.max(hi - lo)) / (resolution - 1)
    counts = np.maximum(np.ceil((hi - lo) / h - 1e-9).astype(int) + 1, 2)
    return tuple(lo[i] + h * np.arange(counts[i]) for i in range(3))


def udf_volume(field, lo, hi, resolution: int = GRID_RESOLUTION) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    """field on the grid ``grid_axes(lo, hi, resolution)``: (volume (nx, ny, nz) float32 indexed
    [ix, iy, iz], (xs, ys, zs))."""
    axes = grid_axes(lo, hi, resolution)
    points = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    return _evaluate(field, points), axes


def isosurface(volume: np.ndarray, axes, level: float) -> tuple[np.ndarray, np.ndarray]:
    """The level set {field = level} of a grid volume (nx, ny, nz) sampled at ``axes`` (three
    evenly spaced 1-D arrays), by open3d's flying edges (marching cubes). Returns vertices
    (V, 3) float32 in scene units and triangles (F, 3) int32; both empty when the level is
    not crossed."""
    from vger_jax._env import import_open3d  # loads the libusb that open3d's Linux wheels link

    o3d = import_open3d()

    volume = np.asarray(volume, np.float32)
    if not (np.nanmin(volume) < level < np.nanmax(volume)):
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32)
    # open3d indexes the volume [z, y, x] and puts voxel [k, j, i] at (i, j, k).
    tensor = o3d.core.Tensor(np.ascontiguousarray(volume.transpose(2, 1, 0)))  # pyright: ignore[reportCallIssue]  (open3d's stubs omit Tensor(ndarray))
    mesh = o3d.t.geometry.TriangleMesh.create_isosurfaces(tensor, [float(level)])
    if "positions" not in mesh.vertex or len(mesh.vertex.positions) == 0:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32)
    index = mesh.vertex.positions.numpy().astype(np.float64)
    origin = np.array([a[0] for a in axes])
    spacing = np.array([a[1] - a[0] for a in axes])
    vertices = (origin + index * spacing).astype(np.float32)
    return vertices, mesh.triangle.indices.numpy().astype(np.int32)


# A slice plane: the scene axes its image's columns and rows run along, and the rotation that
# takes the image node's local frame (x: columns, y: rows, z: normal) onto them (right-handed).
SLICE_PLANES = {
    "z": ((0, 1), np.array([[1.0, 0, 0], [0, 1, 0], [0, 0, 1]])),
    "y": ((0, 2), np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])),
    "x": ((1, 2), np.array([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]])),
}


def slice_values(field, axis: str, position: float, lo, hi, resolution: int = SLICE_RESOLUTION) -> np.ndarray:
    """field on the plane {x[axis] = position} over the box [lo, hi], as an image (rows, cols):
    columns run along the plane's first axis, rows along its second, both increasing. That is
    how viser lays an image on its plane (OpenCV-style: column index along the node's local
    +x, row index along its local +y, row 0 at −y), so with ``SLICE_PLANES``' rotation each
    pixel is drawn where it was sampled."""
    (u, v), _ = SLICE_PLANES[axis]
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    h = max(hi[u] - lo[u], hi[v] - lo[v]) / (resolution - 1)
    us = np.linspace(lo[u], hi[u], max(int(round((hi[u] - lo[u]) / h)) + 1, 2))
    vs = np.linspace(lo[v], hi[v], max(int(round((hi[v] - lo[v]) / h)) + 1, 2))
    points = np.zeros((len(vs), len(us), 3))
    points[..., u] = us[None, :]
    points[..., v] = vs[:, None]
    points[..., "xyz".index(axis)] = position
    return _evaluate(field, points)


def slice_rgb(values: np.ndarray, vmax: float, level: float, line_width: float) -> np.ndarray:
    """Distances (rows, cols) to RGB uint8: viridis over [0, vmax], with the iso level drawn
    white where |d − level| < line_width (scene units)."""
    from matplotlib import colormaps

    rgb = colormaps["viridis"](np.clip(values / max(vmax, 1e-12), 0.0, 1.0))[..., :3]
    rgb[np.abs(values - level) < line_width] = 1.0
    return (255 * rgb).round().astype(np.uint8)


# --- the page (viser) -------------------------------------------------------------------


def _subsample(points: np.ndarray, colors, limit: int, seed: int = 0):
    if len(points) <= limit:
        return points, colors
    keep = np.sort(np.random.default_rng(seed).choice(len(points), limit, replace=False))
    return points[keep], None if colors is None else colors[keep]


def _trajectory_segments(rollout: RolloutView) -> tuple[np.ndarray, np.ndarray]:
    """(segments (N, 2, 3), colors (N, 2, 3) uint8) of every trajectory up to its arrival,
    strided in time to stay under MAX_SEGMENTS."""
    traj = rollout.trajectories
    total = traj.shape[0] * (traj.shape[1] - 1)
    stride = max(1, math.ceil(total / MAX_SEGMENTS))
    segments, colors = [], []
    for b in range(len(traj)):
        end = traj.shape[1] if rollout.reached_step[b] < 0 else min(int(rollout.reached_step[b]) + 2, traj.shape[1])
        path = traj[b, :end]
        path = np.concatenate([path[::stride], path[-1:]]) if len(path) > 1 else path
        if len(path) < 2:
            continue
        seg = np.stack([path[:-1], path[1:]], axis=1)
        segments.append(seg)
        color = SUCCESS_COLOR if rollout.success[b] else FAILURE_COLOR
        colors.append(np.broadcast_to(np.asarray(color, np.uint8), seg.shape).copy())
    if not segments:
        return np.zeros((0, 2, 3), np.float32), np.zeros((0, 2, 3), np.uint8)
    return np.concatenate(segments).astype(np.float32), np.concatenate(colors)


def _path_segments(path: np.ndarray) -> np.ndarray:
    return np.stack([path[:-1], path[1:]], axis=1).astype(np.float32)


def _synthetic_line(data: ViewData) -> str:
    backends = (data.manifest or {}).get("backends")
    named = [f"{k}: {v}" for k, v in backends.items() if v] if isinstance(backends, dict) else []
    detail = f" Backends: {', '.join(named)}." if named else ""
    if data.synthetic is True:
        note = (data.synthetic_note or "made from synthetic data, not a real image").strip().rstrip(".")
        note = note[len("synthetic:") :].strip() if note.lower().startswith("synthetic:") else note
        return f"**SYNTHETIC run**: {note}.{detail}"
    if data.synthetic is False:
        return f"Real run (not synthetic).{detail}"
    return "Synthetic or not: not recorded (no manifest.json, no fit metrics)."


class _Page:
    """Builds the scene and GUI on a server and keeps the handles the callbacks change."""

    slice: Any  # the UDF slice image handle, made by the slice callback (an annotation only)

    def __init__(self, server, data: ViewData, resolution: int):
        self.server, self.data = server, data
        self.lo, self.hi = data.bounds()
        self.extent = float(np.max(self.hi - self.lo))
        server.scene.set_up_direction("+z")
        # A hemisphere light instead of viser's default image-based lighting: prefiltering the
        # HDRI costs a software-rendered browser (no GPU, e.g. a remote or headless machine)
        # some 15 s before the first frame; the scene reads as well without it.
        server.scene.configure_environment_map(None)
        server.scene.add_light_hemisphere(
            "/light", sky_color=(255, 255, 255), ground_color=(120, 120, 130), intensity=1.5
        )
        center = 0.5 * (self.lo + self.hi)
        server.initial_camera.look_at = tuple(center)
        server.initial_camera.position = tuple(center + self.extent * np.array([0.55, -0.85, 0.5]))
        gui = server.gui
        gui.add_markdown(
            f"### vger view: {data.root.name or data.root}\n{_synthetic_line(data)}\n\n"
            f"Showing: {', '.join(data.parts())}."
        )
        if data.notes:
            gui.add_markdown("<small>" + "; ".join(data.notes) + "</small>")
        self._clouds()
        if data.udf is not None:
            self._udf(resolution)
        if data.rollout is not None:
            self._rollout()
        if data.arm is not None:
            self._arm()

    def _clouds(self):
        if not self.data.clouds:
            return
        folder = self.server.gui.add_folder("Point clouds")
        size = 0.004 * self.extent
        handles = {}
        with folder:
            for i, (name, cloud) in enumerate(self.data.clouds.items()):
                points, colors = _subsample(cloud.points, cloud.colors, MAX_CLOUD_POINTS, seed=i)
                color = colors if colors is not None else DEFAULT_CLOUD_COLORS[name]
                # One cloud at a time by default: the fused cloud, else the first there is.
                visible = i == 0
                slug = name.replace(" ", "_").replace("-", "_")
                handles[name] = self.server.scene.add_point_cloud(
                    f"/clouds/{slug}", points, color, point_size=size, point_shape="rounded", visible=visible
                )
                box = self.server.gui.add_checkbox(f"{name} ({len(cloud.points)} pts)", visible, hint=str(cloud.source))
                box.on_update(lambda event, h=handles[name]: setattr(h, "visible", event.target.value))
            slider = self.server.gui.add_slider(
                "point size", 0.0005 * self.extent, 0.02 * self.extent, 0.0005 * self.extent, size
            )

            @slider.on_update
            def _(event):
                for h in handles.values():
                    h.point_size = event.target.value

    def _udf(self, resolution: int):
        scene, gui = self.server.scene, self.server.gui
        field = self.data.udf
        lo, hi = self.data.udf_box()
        volume, axes = udf_volume(field, lo, hi, resolution)
        h = float(axes[0][1] - axes[0][0])
        finite = volume[np.isfinite(volume)]
        vmax = float(np.quantile(finite, 0.99))
        level_lo, level_hi = 0.5 * h, max(float(np.quantile(finite, 0.5)), h)
        level0 = float(np.clip(max(2 * h, float(np.quantile(finite, 0.01))), level_lo, level_hi))
        # The slice starts through the goal (as rollout.png's), else through the middle.
        goal = (
            self.data.rollout.goal
            if self.data.rollout is not None
            else (self.data.arm.goal if self.data.arm is not None else 0.5 * (lo + hi))
        )
        state = {"level": level0, "axis": "z", "position": float(np.clip(goal[2], lo[2], hi[2]))}
        self.surface = None

        def draw_surface():
            vertices, faces = isosurface(volume, axes, state["level"])
            if len(faces):  # the same name replaces the node
                self.surface = scene.add_mesh_simple(
                    "/udf/isosurface",
                    vertices,
                    faces,
                    color=SURFACE_COLOR,
                    opacity=0.6,
                    side="double",
                    visible=iso_box.value,
                )
            elif self.surface is not None:
                self.surface.remove()
                self.surface = None
            surface_note.content = f"<small>{len(faces)} triangles at d = {state['level']:.4g}</small>"

        def draw_slice():
            axis = state["axis"]
            (u, v), rotation = SLICE_PLANES[axis]
            values = slice_values(field, axis, state["position"], lo, hi)
            rgb = slice_rgb(
                values, vmax, state["level"], line_width=0.6 * float(np.max(hi - lo)) / (SLICE_RESOLUTION - 1)
            )
            center = 0.5 * (lo + hi)
            center["xyz".index(axis)] = state["position"]
            from viser import transforms

            self.slice = scene.add_image(
                "/udf/slice",
                rgb,
                render_width=float(hi[u] - lo[u]),
                render_height=float(hi[v] - lo[v]),
                format="png",
                wxyz=transforms.SO3.from_matrix(rotation).wxyz,
                position=tuple(center),
                visible=slice_box.value,
            )

        with gui.add_folder("UDF"):
            iso_box = gui.add_checkbox("iso-surface", True, hint="marching cubes of the UDF grid")
            level = gui.add_slider(
                "iso level d",
                level_lo,
                level_hi,
                (level_hi - level_lo) / 200,
                level0,
                hint="distance of the surface shown (scene units)",
            )
            surface_note = gui.add_markdown("")
            slice_box = gui.add_checkbox(
                "slice", True, hint="a plane coloured by distance (viridis, 0..99th percentile); white: the iso level"
            )
            axis = gui.add_dropdown("slice axis", ("z", "y", "x"), initial_value="z")
            position = gui.add_slider(
                "slice position", float(lo[2]), float(hi[2]), float(hi[2] - lo[2]) / 200, state["position"]
            )
            gui.add_markdown(
                f"<small>grid {volume.shape[0]}×{volume.shape[1]}×{volume.shape[2]}, "
                f"spacing {h:.3g}, over the box the fit covered; from {self.data.udf_dir}</small>"
            )
        draw_surface()
        draw_slice()

        @iso_box.on_update
        def _(event):
            if self.surface is not None:
                self.surface.visible = event.target.value

        @slice_box.on_update
        def _(event):
            self.slice.visible = event.target.value

        @level.on_update
        def _(event):
            state["level"] = float(event.target.value)
            draw_surface()
            draw_slice()

        @axis.on_update
        def _(event):
            state["axis"] = event.target.value
            i = "xyz".index(state["axis"])
            state["position"] = float(0.5 * (lo[i] + hi[i]))
            position.min, position.max = float(lo[i]), float(hi[i])
            position.step = float(hi[i] - lo[i]) / 200
            position.value = state["position"]
            draw_slice()

        @position.on_update
        def _(event):
            state["position"] = float(event.target.value)
            draw_slice()

    def _rollout(self):
        scene, gui, r = self.server.scene, self.server.gui, self.data.rollout
        assert r is not None  # called only when the run folder has rollouts
        segments, colors = _trajectory_segments(r)
        marker = 0.01 * self.extent
        lines = scene.add_line_segments(
            "/rollout/trajectories", segments, colors, thickness=2.0, thickness_units="screen"
        )
        starts = scene.add_point_cloud(
            "/rollout/starts",
            r.starts.astype(np.float32),
            np.where(r.success[:, None], SUCCESS_COLOR, FAILURE_COLOR).astype(np.uint8),
            point_size=2 * marker,
            point_shape="circle",
        )
        goal = scene.add_icosphere("/rollout/goal", radius=2 * marker, color=GOAL_COLOR, position=tuple(r.goal))
        with gui.add_folder("Rollouts"):
            gui.add_markdown(
                f"{int(r.success.sum())} of {len(r.success)} succeeded (green; red: not reached or "
                f"closer than {r.robot_radius:g} to the surface). Dots: starts; gold: goal."
            )
            box = gui.add_checkbox("trajectories", True, hint=str(r.source))
            marks = gui.add_checkbox("start and goal markers", True)
        box.on_update(lambda event: setattr(lines, "visible", event.target.value))

        @marks.on_update
        def _(event):
            starts.visible = goal.visible = event.target.value

    def _arm(self):
        scene, gui, a = self.server.scene, self.server.gui, self.data.arm
        assert a is not None  # called only when the run folder has arm rollouts
        batch, steps, n_spheres = a.sphere_paths.shape[:3]
        nominal = a.sphere_radius is None
        radius: np.ndarray = np.full(n_spheres, 0.01 * self.extent) if nominal else a.sphere_radius  # pyright: ignore[reportAssignmentType]  (nominal: sphere_radius is None)
        state = {"b": 0, "t": 0, "playing": False}
        spheres = [
            scene.add_icosphere(
                f"/arm/spheres/{s}",
                radius=float(radius[s]),
                color=SPHERE_COLOR,
                subdivisions=2,
                opacity=0.85,
                position=tuple(a.sphere_paths[0, 0, s]),
            )
            for s in range(n_spheres)
        ]
        capsule_radius = np.minimum(radius[:-1], radius[1:])
        capsules: dict[int, Any] = {}

        def draw_capsules():
            # A capsule between consecutive link spheres: a cylinder of the smaller radius, the
            # two spheres its caps. Its length changes where the pair spans a joint, so each is
            # re-added (same name: replaced) at its length.
            b, t = state["b"], state["t"]
            for s, (mid, wxyz, length) in enumerate(capsule_poses(a.sphere_paths[b, t])):
                capsules[s] = scene.add_cylinder(
                    f"/arm/capsules/{s}",
                    radius=float(capsule_radius[s]),
                    height=max(float(length), 1e-9),
                    color=SPHERE_COLOR,
                    radial_segments=16,
                    opacity=0.85,
                    wxyz=tuple(wxyz),
                    position=tuple(mid),
                    visible=capsule_box.value,
                )

        ee = scene.add_icosphere(
            "/arm/ee", radius=0.5 * float(radius.min()), color=EE_COLOR, position=tuple(a.ee_path[0, 0])
        )
        scene.add_icosphere("/arm/goal", radius=0.01 * self.extent, color=GOAL_COLOR, position=tuple(a.goal))
        paths = {}

        def draw_paths():
            b = state["b"]
            paths["ee"] = scene.add_line_segments(
                "/arm/ee_path",
                _path_segments(a.ee_path[b]),
                EE_COLOR,
                thickness=3.0,
                thickness_units="screen",
                visible=path_box.value,
            )
            if a.compare_ee_path is not None:
                assert compare_box is not None  # made when compare_ee_path is
                paths["compare"] = scene.add_line_segments(
                    "/arm/compare_ee_path",
                    _path_segments(a.compare_ee_path[b]),
                    COMPARE_COLOR,
                    thickness=2.0,
                    thickness_units="screen",
                    visible=compare_box.value,
                )

        def place():
            b, t = state["b"], state["t"]
            with self.server.atomic():
                for s, handle in enumerate(spheres):
                    handle.position = tuple(a.sphere_paths[b, t, s])
                ee.position = tuple(a.ee_path[b, t])
                draw_capsules()

        with gui.add_folder("Arm"):
            gui.add_markdown(
                f"{a.model or 'arm'}, {a.mode.replace('_', '-')} control: {batch} rollout(s) of "
                f"{steps - 1} steps of {a.dt:g} s" + (" (sphere radii nominal)" if nominal else "")
            )
            time_slider = gui.add_slider("time step", 0, steps - 1, 1, 0, hint="control step (× dt s)")
            play_button = gui.add_button("play", hint="play / pause the time slider (loops)")
            rollout_slider = gui.add_slider("rollout", 0, batch - 1, 1, 0) if batch > 1 else None
            sphere_box = gui.add_checkbox("link spheres", True)
            capsule_box = gui.add_checkbox("link capsules", True)
            path_box = gui.add_checkbox(f"end-effector path ({a.mode.replace('_', '-')})", True)
            compare_box = (
                gui.add_checkbox(f"end-effector path ({(a.compare_mode or 'other').replace('_', '-')})", True)
                if a.compare_ee_path is not None
                else None
            )
        draw_paths()
        draw_capsules()

        @time_slider.on_update
        def _(event):
            state["t"] = int(event.target.value)
            place()

        def play():
            # Advances the slider (whose update moves the arm) until paused; the last step
            # wraps to the first.
            period = 1.0 / PLAY_FPS
            while state["playing"]:
                time.sleep(period)
                if state["playing"]:
                    time_slider.value = (int(time_slider.value) + 1) % steps

        @play_button.on_click
        def _(event):
            state["playing"] = not state["playing"]
            play_button.label = "pause" if state["playing"] else "play"
            if state["playing"]:
                threading.Thread(target=play, name="vger-view-play", daemon=True).start()

        @capsule_box.on_update
        def _(event):
            for handle in capsules.values():
                handle.visible = event.target.value

        if rollout_slider is not None:

            @rollout_slider.on_update
            def _(event):
                state["b"] = int(event.target.value)
                place()
                draw_paths()

        @sphere_box.on_update
        def _(event):
            for handle in spheres + [ee]:
                handle.visible = event.target.value

        path_box.on_update(lambda event: setattr(paths["ee"], "visible", event.target.value))
        if compare_box is not None:
            compare_box.on_update(lambda event: setattr(paths["compare"], "visible", event.target.value))


def capsule_poses(centers: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """The capsules between consecutive sphere centres (S, 3): for each pair (s, s+1) its
    midpoint (3,), the unit quaternion wxyz (4,) turning +z onto the direction from s to s+1
    (viser's cylinders lie along z) and the distance between the centres."""
    centers = np.asarray(centers, np.float64)
    out = []
    for p0, p1 in zip(centers[:-1], centers[1:]):
        d = p1 - p0
        length = float(np.linalg.norm(d))
        u = d / length if length > 0 else np.array([0.0, 0.0, 1.0])
        if u[2] < -1.0 + 1e-12:  # opposite to +z: half a turn about x
            q = np.array([0.0, 1.0, 0.0, 0.0])
        else:  # the half-way rotation: w = 1 + z·u, axis z × u
            q = np.array([1.0 + u[2], -u[1], u[0], 0.0])
            q /= np.linalg.norm(q)
        out.append((0.5 * (p0 + p1), q, length))
    return out


def serve_viewer(
    path,
    host: str = "127.0.0.1",
    port: int = 8080,
    open_browser: bool = False,
    *,
    resolution: int = GRID_RESOLUTION,
    data: ViewData | None = None,
):
    """Starts the page for ``path`` (see ``load_view_data``) and returns the running
    ``viser.ViserServer`` at once (its ``get_port()`` is the port bound: viser moves to the
    next free one when ``port`` is taken; port 0 takes any free port). ``resolution``: UDF
    samples along the longest side for the iso-surface. Call ``server.stop()`` when done."""
    import viser

    data = data if data is not None else load_view_data(path)
    server = viser.ViserServer(host=host, port=port, label="vger view", verbose=False)
    try:
        server.gui.configure_theme(control_width="medium", show_share_button=False)
        _Page(server, data, resolution)
    except BaseException:
        server.stop()
        raise
    if open_browser:
        import webbrowser

        webbrowser.open(viewer_url(server))
    return server


def viewer_url(server) -> str:
    host = server.get_host()
    return f"http://{'127.0.0.1' if host in ('0.0.0.0', '') else host}:{server.get_port()}"


__all__ = [
    "ArmView",
    "CloudView",
    "NothingToViewError",
    "RolloutView",
    "ViewData",
    "capsule_poses",
    "grid_axes",
    "isosurface",
    "load_view_data",
    "serve_viewer",
    "slice_rgb",
    "slice_values",
    "udf_volume",
    "viewer_url",
]

# ``view_command`` (serve until Ctrl-C) is the command's, in vger_jax.commands.view; the old name
# still resolves here, with a DeprecationWarning.
__getattr__ = forward(__name__, {"vger_jax.commands.view": ("view_command",)})
