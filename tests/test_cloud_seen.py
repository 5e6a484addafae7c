"""``vger_jax.cloud.seen``: the free space an organised one-view scan saw, from its pinhole
model recovered by least squares; and random rollout starts restricted to it."""

import numpy as np
import pytest

from vger_jax.cloud import PointCloud, seen_space

FX, FY, CX, CY = 80.0, 82.0, 39.5, 30.0
H, W = 60, 80


def wall_scan(depth: float = 2.0, holes: bool = True, tilt: float = 0.0) -> PointCloud:
    """An organised scan of a wall at z = ``depth`` (+ ``tilt`` across the image) by a pinhole
    camera at the origin, with a block of no-return pixels (NaN rows) when ``holes``."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    z = depth + tilt * (u - CX) / W
    pts = np.stack([(u - CX) * z / FX, (v - CY) * z / FY, z], -1)
    if holes:
        pts[10:20, 50:70] = np.nan
    return PointCloud(points=pts.reshape(-1, 3).astype(np.float32), grid=(H, W))


def ray(u: float, v: float, z: float) -> np.ndarray:
    return np.array([(u - CX) * z / FX, (v - CY) * z / FY, z])


def test_pinhole_is_recovered_and_contains_only_what_the_sensor_saw():
    seen = seen_space(wall_scan())
    assert seen is not None
    np.testing.assert_allclose([seen.fx, seen.fy, seen.cx, seen.cy], [FX, FY, CX, CY], rtol=1e-4, atol=1e-3)
    assert seen.residual_px < 1e-3
    x = np.stack(
        [
            ray(5, 5, 1.0),  # in front of the wall: seen
            ray(5, 5, 2.5),  # behind the wall: not seen
            ray(60, 15, 1.0),  # on a no-return pixel's ray: unknown, not seen
            ray(-20, 5, 1.0),  # outside the image
            [0.1, 0.1, -1.0],  # behind the sensor
            ray(5, 5, 1.95),  # 5 cm in front of the wall
        ]
    )
    assert seen.contains(x).tolist() == [True, False, False, False, False, True]
    assert seen.contains(x, margin=0.1).tolist() == [True, False, False, False, False, False]


def test_clouds_that_are_not_one_view_in_their_sensor_frame_have_no_seen_space():
    scan = wall_scan()
    assert seen_space(PointCloud(points=scan.points)) is None  # no pixel grid
    tilted = wall_scan(tilt=1.0)
    assert seen_space(tilted) is not None
    moved = tilted.points + np.array([0.3, 0.0, 0.0], np.float32)  # out of the sensor's frame
    assert seen_space(PointCloud(points=moved, grid=(H, W))) is None
    two = np.concatenate([scan.points, scan.points])
    assert seen_space(PointCloud(points=two, grid=(H, W))) is None  # two views
    empty = np.full_like(scan.points, np.nan)
    assert seen_space(PointCloud(points=empty, grid=(H, W))) is None


@pytest.mark.parametrize("name", ["table_scene_mug_stereo_textured.pcd", "office1.pcd"])
def test_the_committed_real_scans_are_pinhole_views(name):
    from pathlib import Path

    from vger_jax.cloud import load_cloud

    cloud = load_cloud(Path(__file__).resolve().parents[1] / "experiments" / "data" / "real_scans" / name)
    seen = seen_space(cloud)
    assert seen is not None and seen.residual_px < 0.05
    pts = np.asarray(cloud.points, np.float64)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    assert seen.contains(0.5 * pts[:1000]).mean() > 0.99  # half-way to a return: seen
    assert not seen.contains(1.5 * pts[:1000]).any()  # beyond it: behind the surface


def test_random_starts_are_drawn_where_the_scan_saw(tmp_path, monkeypatch):
    """``rollout_command(..., cloud=organised scan)``: by default the random starts lie in the
    scan's seen space; with starts_in="box" some do not; the metrics say which."""
    from vger_jax.commands import rollout as command
    from vger_jax.commands.rollout import rollout_command
    from vger_jax.policy import sphere

    d = np.random.default_rng(0).normal(size=(500, 3))
    points = 0.3 * d / np.linalg.norm(d, axis=-1, keepdims=True) + np.array([0.0, 0.0, 1.2])
    monkeypatch.setattr(command, "_load_udf", lambda udf_dir: (sphere([0.0, 0.0, 1.2], 0.3), points))
    monkeypatch.setattr(command, "render_rollout_figures", lambda *a, **k: {})
    scan = wall_scan(depth=1.6, holes=False)  # the wall behind the sphere, seen from the origin
    seen = seen_space(scan)
    assert seen is not None
    kwargs = dict(random_starts=24, steps=5, dt=0.02, seed=3, integrator="euler", guidance="none", cloud=scan)
    inside = rollout_command(tmp_path / "udf", [0.0, 0.0, 0.6], out=tmp_path / "seen", **kwargs)
    anywhere = rollout_command(tmp_path / "udf", [0.0, 0.0, 0.6], out=tmp_path / "box", starts_in="box", **kwargs)
    assert inside["starts_in"] == "seen" and "free space the scan saw" in inside["start_source"]
    assert anywhere["starts_in"] == "box"
    assert seen.contains(np.asarray(inside["per_trajectory"]["start"])).all()
    assert not seen.contains(np.asarray(anywhere["per_trajectory"]["start"])).all()
    with pytest.raises(ValueError, match="starts_in"):
        rollout_command(tmp_path / "udf", [0.0, 0.0, 0.6], out=tmp_path / "x", starts_in="front", **kwargs)
