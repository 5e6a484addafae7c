"""A run as a viser scene file: shared and opened without a Python server.

``export_viser_scene(run_dir, path)`` reads a run folder (or a bare ``vger fit`` /
``rollout`` / ``arm`` folder: ``vger_jax.viz.viewer.load_view_data``), builds the scene on a
transient ``viser.ViserServer`` bound to 127.0.0.1 (stopped before returning) and records it
with viser's scene serializer: the clouds, the UDF's iso-surface (``exports.mesh``), the
rollouts (green: reached without collision, red: not) with start and goal markers, the arm's
end-effector path, and then the motion — the rollouts' current positions and the arm's link
spheres (coloured by their clearance in the UDF where both are there) stepping over time,
``insert_sleep`` between frames, so the file plays back as an animation.

Two files can come out of one call:

* ``scene.viser`` (``StateSerializer.serialize()``): viser's recording format (zstd-compressed
  msgpack). To view it, serve a folder holding it and viser's client build — the installed
  package ships one, ``python -c "import viser, pathlib; print(pathlib.Path(viser.__file__).parent
  / 'client' / 'build' / 'index.html')"`` — over HTTP (browsers refuse ``fetch`` from
  ``file://``)::

      cp "$(python -c 'import viser,pathlib;print(pathlib.Path(viser.__file__).parent/"client"/"build"/"index.html")')" RUN/
      python -m http.server -d RUN 8000
      # open http://localhost:8000/index.html?playbackPath=scene.viser

  (``viser-build-client --out-dir DIR`` rebuilds the client, but needs Node.js.)
* ``scene.html`` (``StateSerializer.as_html()``): the same recording embedded in viser's client,
  one self-contained file that any browser opens directly (no server, no network).
"""

from __future__ import annotations

import contextlib
import io
import os
from pathlib import Path
from typing import Any

import numpy as np

from vger_jax.storage import atomic_write_bytes, atomic_write_text

SCENE_FILE = "scene.viser"
SCENE_HTML = "scene.html"
MAX_CLOUD_POINTS = 200_000  # points per cloud in the file (uniform random subsample above)
MOTION_FRAMES = 60  # time steps of the recorded motion
MOTION_SECONDS = 6.0  # playback length of the motion
MESH_RESOLUTION = 64  # grid samples along the box's longest side for the UDF iso-surface

SUCCESS_COLOR = (40, 170, 70)
FAILURE_COLOR = (220, 50, 40)
GOAL_COLOR = (250, 190, 20)
CLOUD_COLORS = {
    "fused cloud": (70, 110, 220),
    "single-view cloud": (230, 120, 30),
    "UDF training points": (120, 120, 120),
}
SURFACE_COLOR = (150, 200, 240)
EE_COLOR = (30, 90, 230)


def _subsample(points: np.ndarray, colors, limit: int, seed: int = 0):
    if len(points) <= limit:
        return points, colors
    keep = np.random.default_rng(seed).choice(len(points), limit, replace=False)
    return points[keep], None if colors is None else colors[keep]


def _segments(paths: np.ndarray) -> np.ndarray:
    """(B, T, 3) polylines -> (B·(T−1), 2, 3) segments."""
    return np.stack([paths[:, :-1], paths[:, 1:]], axis=2).reshape(-1, 2, 3)


def _clearance_colors(values: np.ndarray, top: float) -> np.ndarray:
    """(S,) clearances -> (S, 3) uint8, red at <= 0 through yellow to green at >= top."""
    t = np.clip(np.nan_to_num(values, nan=0.0) / max(top, 1e-9), 0.0, 1.0)[:, None]
    red, yellow, green = np.array([215, 48, 39.0]), np.array([254, 224, 139.0]), np.array([26, 152, 80.0])
    return np.where(t < 0.5, red + (yellow - red) * (2 * t), yellow + (green - yellow) * (2 * t - 1)).astype(np.uint8)


def build_scene(server: Any, data: Any, *, mesh_resolution: int = MESH_RESOLUTION) -> list:
    """Adds the static parts of ``data`` (a ``ViewData``) to ``server.scene``; returns the
    per-frame updates of the moving parts: callables ``update(fraction in [0, 1])``."""
    scene = server.scene
    lo, hi = data.bounds()
    span = float(np.max(hi - lo))
    # As the viewer: a hemisphere light, no image-based lighting (its prefiltering stalls a
    # software-rendered browser), the camera looking at the content from the front-right.
    scene.set_up_direction("+z")
    scene.configure_environment_map(None)
    scene.add_light_hemisphere("/light", sky_color=(255, 255, 255), ground_color=(120, 120, 130), intensity=1.5)
    center = 0.5 * (lo + hi)
    server.initial_camera.look_at = tuple(map(float, center))
    server.initial_camera.position = tuple(map(float, center + span * np.array([0.55, -0.85, 0.5])))
    for name, cloud in data.clouds.items():
        points, colors = _subsample(np.asarray(cloud.points, np.float32), cloud.colors, MAX_CLOUD_POINTS)
        color = colors if colors is not None else np.asarray(CLOUD_COLORS.get(name, (120, 120, 120)), np.uint8)
        scene.add_point_cloud(
            f"/clouds/{name.replace(' ', '_')}", points, color, point_size=0.004 * span, point_shape="circle"
        )
    if data.udf is not None:
        from vger_jax.exports.mesh import udf_mesh

        box_lo, box_hi = data.udf_box()
        mesh = udf_mesh(data.udf, lo=box_lo, hi=box_hi, resolution=mesh_resolution)
        if len(mesh.faces):
            scene.add_mesh_simple(
                "/udf/isosurface", mesh.vertices, mesh.faces, color=SURFACE_COLOR, opacity=0.5, side="double"
            )
    updates = []
    if data.rollout is not None:
        r = data.rollout
        ok = np.asarray(r.success, bool)
        per_path = np.where(ok[:, None], np.array(SUCCESS_COLOR), np.array(FAILURE_COLOR)).astype(np.uint8)
        traj = np.asarray(r.trajectories, np.float32)
        seg = _segments(traj)
        seg_colors = np.repeat(per_path, traj.shape[1] - 1, axis=0)[:, None, :].repeat(2, axis=1)
        scene.add_line_segments("/rollout/paths", seg, seg_colors, thickness=0.003 * span)
        scene.add_point_cloud("/rollout/starts", traj[:, 0], per_path, point_size=0.012 * span, point_shape="circle")
        scene.add_icosphere("/rollout/goal", radius=0.012 * span, color=GOAL_COLOR, position=tuple(map(float, r.goal)))
        heads = scene.add_point_cloud(
            "/rollout/now", traj[:, 0], per_path, point_size=0.02 * span, point_shape="circle"
        )

        def move_heads(fraction: float, heads=heads, traj=traj) -> None:
            heads.points = traj[:, int(round(fraction * (traj.shape[1] - 1)))]

        updates.append(move_heads)
    if data.arm is not None:
        a = data.arm
        ee = np.asarray(a.ee_path, np.float32)
        scene.add_line_segments("/arm/ee_path", _segments(ee), np.asarray(EE_COLOR, np.uint8), thickness=0.003 * span)
        scene.add_icosphere("/arm/goal", radius=0.012 * span, color=GOAL_COLOR, position=tuple(map(float, a.goal)))
        spheres = np.asarray(a.sphere_paths[0], np.float32)  # (T+1, S, 3): the first arm run
        radius = np.asarray(
            a.sphere_radius if a.sphere_radius is not None else np.full(spheres.shape[1], 0.04), np.float32
        )
        if data.udf is not None:
            from vger_jax.exports.mesh import evaluate_field

            clearance = evaluate_field(data.udf, spheres) - radius[None]
        else:
            clearance = np.full(spheres.shape[:2], np.nan, np.float32)
        top = float(np.nanmax(clearance)) if np.isfinite(clearance).any() else 1.0
        import trimesh

        unit = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        ident = np.tile(np.array([1.0, 0.0, 0.0, 0.0], np.float32), (spheres.shape[1], 1))
        balls = scene.add_batched_meshes_simple(
            "/arm/spheres",
            np.asarray(unit.vertices, np.float32),
            np.asarray(unit.faces, np.int32),
            ident,
            spheres[0],
            batched_scales=radius,
            batched_colors=_clearance_colors(clearance[0], top),
            opacity=0.8,
        )

        def move_arm(fraction: float, balls=balls, spheres=spheres, clearance=clearance, top=top) -> None:
            t = int(round(fraction * (spheres.shape[0] - 1)))
            balls.batched_positions = spheres[t]
            balls.batched_colors = _clearance_colors(clearance[t], top)

        updates.append(move_arm)
    return updates


def export_viser_scene(
    run_dir: str | os.PathLike,
    path: str | os.PathLike | None = None,
    *,
    html: str | os.PathLike | bool | None = True,
    frames: int = MOTION_FRAMES,
    seconds: float = MOTION_SECONDS,
    mesh_resolution: int = MESH_RESOLUTION,
) -> dict:
    """Writes ``run_dir``'s scene as a viser recording (and, with ``html``, a self-contained
    HTML page); see the module docstring for how to open them.

    path: the .viser file (default ``run_dir/scene.viser``); html: True for ``scene.html``
    beside it, a path, or False/None for none; frames, seconds: the recorded motion.
    Returns {"viser": path, "html": path or None, "parts": [...], "frames": n, "bytes": size}.
    """
    import viser

    from vger_jax.viz.viewer import load_view_data

    run_dir = Path(run_dir)
    data = load_view_data(run_dir)
    path = Path(path) if path is not None else run_dir / SCENE_FILE
    html_path = (path.with_name(SCENE_HTML) if html is True else Path(html)) if html else None
    # viser prints a banner on start and a line on stop whatever ``verbose`` says; a library keeps quiet.
    quiet = contextlib.redirect_stdout(io.StringIO())
    quiet.__enter__()
    server = viser.ViserServer(host="127.0.0.1", port=8080, label="vger scene export", verbose=False)
    try:
        updates = build_scene(server, data, mesh_resolution=mesh_resolution)
        recorders = [server.get_scene_serializer() for _ in range(2 if html_path else 1)]
        n = max(int(frames), 1) if updates else 0
        for i in range(n):
            for update in updates:
                update(i / max(n - 1, 1))
            server.flush()
            for rec in recorders:
                rec.insert_sleep(float(seconds) / max(n, 1))
        blob = recorders[0].serialize()
        page = recorders[1].as_html() if html_path else None
    finally:
        server.stop()
        quiet.__exit__(None, None, None)
    atomic_write_bytes(path, blob)
    if html_path is not None:
        atomic_write_text(html_path, page)  # pyright: ignore[reportArgumentType]  (page is made when html_path is)
    return {
        "viser": str(path),
        "html": None if html_path is None else str(html_path),
        "parts": data.parts(),
        "frames": n,
        "bytes": len(blob),
        "synthetic": data.synthetic,
    }
