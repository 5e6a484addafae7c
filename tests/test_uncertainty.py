"""vger_jax.uncertainty: per-point uncertainty, the field u(x), the inflated policy, the
hallucination model, and the experiment's quick run."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from _experiments import load_experiment
from vger_jax.cloud import PointCloud, subsample_cloud
from vger_jax.host.cameras import look_at_camera
from vger_jax.host.hallucination import HallucinatingFusion
from vger_jax.host.interface import (
    CONFIDENCE_KIND_DUST3R,
    CONFIDENCE_KIND_NONE,
    CONFIDENCE_KIND_SYNTHETIC,
    Cameras,
    subsample_frames,
)
from vger_jax.host.offline import DepthFusion
from vger_jax.policy import box, make_policy, point_cloud_distance, rollout, sphere, union
from vger_jax.uncertainty import (
    InflatedField,
    UncertaintyConfig,
    combine_uncertainty,
    confidence_uncertainty,
    frame_uncertainty,
    inflate,
    load_point_uncertainty,
    point_uncertainty,
    prepare_uncertain_cloud,
    save_point_uncertainty,
    training_point_uncertainty,
    uncertainty_aware_field,
    uncertainty_field,
    view_angles,
)

# float64 agreement of the kernel regression with a NumPy reference.
KERNEL_TOLERANCE = 1e-12
# Central finite differences in float64 with step 1e-6 on a smooth kernel.
FD_STEP = 1e-6
FD_TOLERANCE = 1e-6
# The inflated sphere and the larger sphere differ only by rounding of sum(softmax) = 1 in
# float64; trajectories of 400 Euler steps then agree to this.
INFLATED_SPHERE_TOLERANCE = 1e-9
# Points carried through prepare_cloud go world -> [-1, 1] -> world in float64 from float32.
ROUNDTRIP_TOLERANCE = 1e-5
# 1 - (1 - u) in float32, u in [0, 1].
U_ROUNDTRIP_TOLERANCE = 1e-6
# Angles from float64 camera axes.
ANGLE_TOLERANCE_DEG = 1e-6


def _rollouts(field, starts, goal, steps=300, dt=0.02):
    return np.asarray(rollout(make_policy(field, goal), starts, steps=steps, dt=dt, goal_tolerance=0.01).trajectories)


# ----------------------------------------------------------------------------- the field u(x)


def test_kernel_uncertainty_matches_numpy_reference_and_stays_in_unit_interval(x64, rng):
    points = np.concatenate([rng.uniform(-1, 1, (300, 3)), [[5.0, 0.0, 0.0]]])  # one point set apart
    u = np.concatenate([rng.uniform(0, 1, 300), [0.123]])
    h = 0.15
    field = uncertainty_field(points, u, h)
    queries = np.concatenate([rng.uniform(-1.5, 1.5, (50, 3)), [[40.0, 0.0, 0.0]]])  # one far from every point
    got = np.asarray(field(jnp.asarray(queries)))
    d2 = np.sum((queries[:, None] - points[None]) ** 2, -1)
    logits = -d2 / (2 * h * h)
    w = np.exp(logits - logits.max(1, keepdims=True))
    want = (w * u).sum(1) / w.sum(1)
    np.testing.assert_allclose(got, want, rtol=0, atol=KERNEL_TOLERANCE)
    assert np.all(got >= 0) and np.all(got <= 1)
    # Far from every point the softmax picks the nearest point's u (here the one set apart), not 0/0.
    assert got[-1] == pytest.approx(0.123, abs=KERNEL_TOLERANCE)
    assert np.isfinite(got).all()


def test_kernel_uncertainty_gradient_matches_finite_differences(x64, rng):
    points = rng.uniform(-1, 1, (200, 3))
    field = uncertainty_field(points, rng.uniform(0, 1, 200), 0.2)
    x = jnp.asarray(rng.uniform(-0.8, 0.8, 3))
    grad = np.asarray(jax.grad(lambda p: field(p))(x))
    fd = np.array([(float(field(x + FD_STEP * e)) - float(field(x - FD_STEP * e))) / (2 * FD_STEP) for e in np.eye(3)])
    np.testing.assert_allclose(grad, fd, rtol=0, atol=FD_TOLERANCE)
    assert np.linalg.norm(grad) > 0


def test_uncertainty_field_and_inflate_reject_bad_input():
    pts = np.zeros((4, 3))
    with pytest.raises(ValueError, match=r"u must lie in \[0, 1\]"):
        uncertainty_field(pts, np.array([0.0, 0.5, 1.5, 0.2]))
    with pytest.raises(ValueError, match="one u per point"):
        uncertainty_field(pts, np.zeros(3))
    with pytest.raises(ValueError, match="bandwidth"):
        uncertainty_field(pts, np.zeros(4), bandwidth=0.0)
    with pytest.raises(ValueError, match="finite"):
        uncertainty_field(np.full((4, 3), np.nan), np.zeros(4))
    u = uncertainty_field(pts, np.zeros(4))
    with pytest.raises(ValueError, match="radius must be finite and >= 0"):
        inflate(sphere([0, 0, 0], 0.1), u, -0.1)
    with pytest.raises(TypeError, match="field must be callable"):
        inflate(3.0, u, 0.1)
    with pytest.raises(ValueError, match="invalid UncertaintyConfig"):
        UncertaintyConfig(frame_weight=2.0)


# ------------------------------------------------------------------------ the inflated policy


def _scene():
    return union(sphere([0.0, 0.0, 0.0], 0.3), box([0.6, 0.5, 0.0], [0.1, 0.1, 0.3]))


def test_zero_radius_or_zero_uncertainty_reproduces_the_plain_policy_bit_for_bit(rng):
    obstacles = _scene()
    goal = jnp.array([0.9, 0.1, 0.05], jnp.float32)
    starts = jnp.array([[-0.9, 0.05, 0.0], [-0.8, -0.2, 0.1], [-0.7, 0.3, -0.1]], jnp.float32)
    surface = rng.uniform(-0.4, 0.4, (500, 3)).astype(np.float32)
    u_random = uncertainty_field(surface, rng.uniform(0, 1, 500))
    u_zero = uncertainty_field(surface, np.zeros(500))
    cloud = point_cloud_distance(surface)
    for field in (obstacles, cloud):
        plain = _rollouts(field, starts, goal)
        assert np.array_equal(_rollouts(inflate(field, u_random, 0.0), starts, goal), plain)
        assert np.array_equal(_rollouts(inflate(field, u_zero, 0.1), starts, goal), plain)
    # ... and a nonzero inflation does change them (the check above can fail).
    assert not np.array_equal(
        _rollouts(inflate(obstacles, u_random, 0.1), starts, goal), _rollouts(obstacles, starts, goal)
    )


def test_full_uncertainty_inflates_a_sphere_into_a_larger_sphere(x64, rng):
    """u = 1 everywhere: f - r = the unsigned distance to a sphere of radius R + r outside it."""
    center, radius, r = np.array([0.0, 0.0, 0.0]), 0.3, 0.1
    ones = uncertainty_field(rng.uniform(-0.5, 0.5, (100, 3)), np.ones(100), 0.1)
    inflated = inflate(sphere(center, radius), ones, r)
    bigger = sphere(center, radius + r)
    x = rng.normal(size=(200, 3))
    x = x / np.linalg.norm(x, axis=1, keepdims=True) * rng.uniform(radius + r + 1e-3, 1.5, (200, 1))
    np.testing.assert_allclose(np.asarray(inflated(jnp.asarray(x))), np.asarray(bigger(jnp.asarray(x))), atol=1e-12)
    goal = jnp.array([1.0, 0.05, 0.0])
    starts = jnp.array([[-1.0, 0.0, 0.0], [-1.0, 0.2, 0.1]])
    np.testing.assert_allclose(
        _rollouts(inflated, starts, goal, steps=400),
        _rollouts(bigger, starts, goal, steps=400),
        atol=INFLATED_SPHERE_TOLERANCE,
    )


def test_clearance_grows_monotonically_with_radius_and_with_uncertainty(x64):
    """A trajectory pushed around a sphere keeps farther from it the larger r x u."""
    center, radius = np.array([0.0, 0.0, 0.0]), 0.3
    obstacle = sphere(center, radius)
    surface = np.random.default_rng(1).normal(size=(400, 3))
    surface = surface / np.linalg.norm(surface, axis=1, keepdims=True) * radius
    goal = jnp.array([1.0, 0.1, 0.0])
    starts = jnp.array([[-1.0, 0.0, 0.0], [-1.0, -0.15, 0.1]])

    def clearance(field):
        tr = _rollouts(field, starts, goal, steps=500)
        return np.min(np.linalg.norm(tr - center, axis=-1) - radius, axis=1)  # exact, per start

    by_radius = [
        clearance(inflate(obstacle, uncertainty_field(surface, np.ones(400)), r)) for r in (0.0, 0.03, 0.06, 0.12)
    ]
    by_level = [
        clearance(inflate(obstacle, uncertainty_field(surface, np.full(400, a)), 0.1)) for a in (0.0, 0.3, 0.6, 1.0)
    ]
    for series in (by_radius, by_level):
        assert np.all(np.diff(np.stack(series), axis=0) > 0), series
    assert np.all(by_radius[0] > 0)  # the plain policy avoids the sphere already; inflation adds margin


def test_gradients_reach_the_radius_through_a_rollout(x64):
    u = uncertainty_field(np.zeros((1, 3)), np.ones(1), 0.1)
    goal = jnp.array([1.0, 0.1, 0.0])

    def loss(r):
        tr = rollout(
            make_policy(InflatedField(sphere([0, 0, 0], 0.3), u, r), goal),
            jnp.array([[-1.0, 0.0, 0.0]]),
            steps=200,
            dt=0.02,
        ).trajectories
        return jnp.sum(tr[0, -1])

    g = jax.grad(loss)(jnp.asarray(0.05))
    fd = (loss(0.05 + 1e-6) - loss(0.05 - 1e-6)) / 2e-6
    assert np.isfinite(g) and float(g) != 0.0
    assert float(g) == pytest.approx(float(fd), rel=1e-4)


# ---------------------------------------------------------------------- per-point uncertainty


def _cameras_at_angles(angles_deg):
    """Cameras on a horizontal circle about the origin; optical-axis angles from camera 0
    equal ``angles_deg``."""
    cams = [
        look_at_camera([2 * np.sin(np.radians(a)), -2 * np.cos(np.radians(a)), 0.0], [0, 0, 0], 32, 24)
        for a in angles_deg
    ]
    return Cameras(np.concatenate([c.K for c in cams]), np.concatenate([c.c2w for c in cams]), 32, 24)


def test_view_angles_and_frame_uncertainty():
    cams = _cameras_at_angles([0.0, 45.0, 90.0, 180.0])
    np.testing.assert_allclose(view_angles(cams), [0, 45, 90, 180], atol=ANGLE_TOLERANCE_DEG)
    u = frame_uncertainty(np.array([0, 1, 2, 3, 1]), cams, full_angle_deg=90.0)
    np.testing.assert_allclose(u, [0.0, 0.5, 1.0, 1.0, 0.5], atol=1e-6)
    np.testing.assert_allclose(frame_uncertainty(np.array([0, 2, 4]), None, measure="index", n_frames=5), [0, 0.5, 1])
    with pytest.raises(ValueError, match="needs the reconstruction's cameras"):
        frame_uncertainty(np.array([0]), None)


def test_confidence_uncertainty_by_kind_and_noisy_or():
    np.testing.assert_allclose(
        confidence_uncertainty(np.array([0.0, 0.25, 1.0, 1.5]), CONFIDENCE_KIND_SYNTHETIC), [1.0, 0.75, 0.0, 0.0]
    )
    x = np.array([-3.0, 0.0, 4.0])
    np.testing.assert_allclose(
        confidence_uncertainty(1 + np.exp(x), CONFIDENCE_KIND_DUST3R), 1 / (1 + np.exp(x)), rtol=1e-6
    )
    assert np.all(confidence_uncertainty(np.ones(3), CONFIDENCE_KIND_NONE) == 0)
    with pytest.raises(ValueError, match="no uncertainty mapping"):
        confidence_uncertainty(np.ones(2), "mystery")
    a, b = np.array([0.0, 0.4, 1.0, 0.0]), np.array([0.0, 0.5, 0.0, 1.0])
    np.testing.assert_allclose(combine_uncertainty(a, b, 1.0, 1.0), [0.0, 0.7, 1.0, 1.0], atol=1e-6)
    np.testing.assert_allclose(combine_uncertainty(a, b, 0.0, 1.0), b, atol=1e-6)


def test_prepare_uncertain_cloud_keeps_u_with_its_point(rng):
    points = rng.uniform(-2, 3, (5000, 3)).astype(np.float32)
    points[7] = np.nan  # dropped as non-finite, like prepare_cloud does

    def u_of(p):  # any function of the point: it must still hold after the preprocessing
        return np.clip((p[:, 0] + 2) / 5, 0, 1)

    u = np.nan_to_num(u_of(points)).astype(np.float32)
    pts_n, u_n, sim, report = prepare_uncertain_cloud(points, u, n_points=800, seed=3)
    assert pts_n.shape == (800, 3) and report["n_finite"] == 4999
    world = sim.to_world(pts_n.astype(np.float64))
    np.testing.assert_allclose(u_n, u_of(world), atol=ROUNDTRIP_TOLERANCE)
    # The same subsample as the UDF stage draws (and as the benchmark's cloud field).
    finite = points[np.isfinite(points).all(1)]
    same = subsample_cloud(PointCloud(finite), 800, seed=3).points
    np.testing.assert_allclose(world, same, atol=ROUNDTRIP_TOLERANCE)
    with pytest.raises(ValueError, match="one uncertainty per point"):
        prepare_uncertain_cloud(points, u[:-1], n_points=10)


def test_training_point_uncertainty_matches_a_fit(rng):
    from vger_jax.udf import UDFConfig, fit_udf

    points = rng.uniform(-1, 1, (600, 3)).astype(np.float32)
    u = rng.uniform(0, 1, 600).astype(np.float32)
    config = UDFConfig(n_points=300, surface_batch=100, hidden_layers=1, width=16, steps=2, steps_per_chunk=2, seed=5)
    result = fit_udf(PointCloud(points), config)
    train, u_train = training_point_uncertainty(points, u, config, fit_result=result)
    np.testing.assert_allclose(train, result.training_points, atol=ROUNDTRIP_TOLERANCE)
    from scipy.spatial import cKDTree

    gap, picked = cKDTree(points.astype(np.float64)).query(result.training_points.astype(np.float64))
    assert gap.max() < ROUNDTRIP_TOLERANCE  # each training point is one of the cloud's
    np.testing.assert_allclose(u_train, u[picked], atol=U_ROUNDTRIP_TOLERANCE)
    with pytest.raises(ValueError, match="are not the"):
        training_point_uncertainty(points, u, config.replace(seed=6), fit_result=result)
    with pytest.raises(ValueError, match="filters by confidence"):
        training_point_uncertainty(points, u, config.replace(confidence_threshold=0.5))


def test_save_and_load_point_uncertainty(tmp_path, rng):
    pts, u = rng.normal(size=(50, 3)).astype(np.float32), rng.uniform(0, 1, 50).astype(np.float32)
    save_point_uncertainty(tmp_path, pts, u, UncertaintyConfig(radius=0.05), synthetic=True, source="test (synthetic)")
    p2, u2, meta = load_point_uncertainty(tmp_path)
    assert np.array_equal(p2, pts) and np.array_equal(u2, u)
    assert meta["synthetic"] is True and meta["config"]["radius"] == 0.05
    with pytest.raises(FileNotFoundError, match="no per-point uncertainty"):
        load_point_uncertainty(tmp_path / "nowhere")


# ------------------------------------------------------------------------ hallucination model


@pytest.fixture(scope="module")
def cabinet_video():
    from vger_jax.evaluation import scene_suite as bench

    case = bench.prepare_case("cabinet", bench.BenchmarkSettings.quick(reference_points=500))
    return case.scene, subsample_frames(case.video, 10)


@pytest.mark.parametrize("mode", ["missing", "displaced", "phantom", "all"])
def test_hallucination_is_deterministic_given_a_seed(cabinet_video, mode):
    scene, video = cabinet_video
    a = HallucinatingFusion(scene, mode=mode, severity=1.0, seed=4).reconstruct(video)
    b = HallucinatingFusion(scene, mode=mode, severity=1.0, seed=4).reconstruct(video)
    c = HallucinatingFusion(scene, mode=mode, severity=1.0, seed=5).reconstruct(video)
    for name in ("points", "confidence", "frame_index", "colors"):
        assert np.array_equal(getattr(a, name), getattr(b, name))
    assert a.points.shape != c.points.shape or not np.array_equal(a.points, c.points)
    assert a.synthetic and "(synthetic)" in a.source and mode in a.source


def test_severity_zero_is_exact_fusion_and_the_input_view_is_never_corrupted(cabinet_video):
    scene, video = cabinet_video
    exact = DepthFusion(scene).reconstruct(video)
    zero = HallucinatingFusion(scene, mode="all", severity=0.0).reconstruct(video)
    for name in ("points", "confidence", "frame_index", "colors"):
        assert np.array_equal(getattr(zero, name), getattr(exact, name))
    model = HallucinatingFusion(scene, mode="all", severity=1.0)
    strength = model.frame_strength(video.cameras)
    assert strength[0] == 0 and strength.max() == 1.0
    bad = model.reconstruct(video)
    for i in np.nonzero(strength == 0)[0]:  # untouched frames: the input view, and those near it
        assert np.array_equal(bad.points[bad.frame_index == i], exact.points[exact.frame_index == i])
        assert np.array_equal(bad.confidence[bad.frame_index == i], exact.confidence[exact.frame_index == i])


def test_displaced_geometry_moves_by_exactly_severity_times_max_shift(cabinet_video):
    scene, video = cabinet_video
    exact = DepthFusion(scene).reconstruct(video)
    model = HallucinatingFusion(scene, mode="displaced", severity=0.5, max_shift=0.08)
    moved = model.reconstruct(video)
    strength = model.frame_strength(video.cameras)
    assert np.array_equal(moved.frame_index, exact.frame_index)
    shift = np.linalg.norm(moved.points.astype(np.float64) - exact.points, axis=1)
    np.testing.assert_allclose(shift, 0.08 * strength[exact.frame_index], atol=1e-5)  # float32 points
    np.testing.assert_allclose(moved.confidence, exact.confidence * (1 - 0.5 * strength[exact.frame_index]), rtol=1e-6)


def test_missing_drops_only_far_frames_and_more_when_severe(cabinet_video):
    scene, video = cabinet_video
    exact = DepthFusion(scene).reconstruct(video)
    counts = {}
    for severity in (0.5, 1.0):
        model = HallucinatingFusion(scene, mode="missing", severity=severity)
        recon, report = model.reconstruct_with_report(video)
        counts[severity] = len(recon)
        assert len(exact) - len(recon) == report["dropped"] > 0
        kept = {tuple(p) for p in recon.points}
        assert all(tuple(p) in kept for p in exact.points[model.frame_strength(video.cameras)[exact.frame_index] == 0])
    assert counts[1.0] < counts[0.5]


def test_phantoms_are_spheres_in_unseen_free_space(cabinet_video):
    scene, video = cabinet_video
    model = HallucinatingFusion(scene, mode="phantom", severity=1.0, seed=2)
    recon, report = model.reconstruct_with_report(video)
    centers = np.asarray(report["phantom_centers"])
    assert len(centers) == model.max_phantoms and report["phantom"] > 0
    assert np.all(scene.signed_distance(centers) > model.phantom_radius)
    on_phantom = (
        np.min(np.abs(np.linalg.norm(recon.points[:, None] - centers[None], axis=-1) - model.phantom_radius), 1) < 1e-4
    )
    strength = model.frame_strength(video.cameras)
    assert on_phantom.sum() == report["phantom"]
    assert np.all(strength[recon.frame_index[on_phantom]] > 0)  # only corrupted frames see them
    # The input view sees none of them: its points are the exact ones.
    exact = DepthFusion(scene).reconstruct(video)
    assert np.array_equal(recon.points[recon.frame_index == 0], exact.points[exact.frame_index == 0])


def test_point_uncertainty_is_higher_far_from_the_input_view(cabinet_video):
    scene, video = cabinet_video
    recon = HallucinatingFusion(scene, mode="displaced", severity=1.0).reconstruct(video)
    u = point_uncertainty(recon)
    far = recon.frame_index == int(np.argmax(view_angles(video.cameras)))
    assert u.min() >= 0 and u.max() <= 1
    assert u[far].min() == pytest.approx(1.0) and u[recon.frame_index == 0].max() < 0.5


# -------------------------------------------------------------------------------- experiment


def test_uncertainty_table_quick(tmp_path):
    module = load_experiment("uncertainty_table")
    payload = module.main(
        [
            "--quick",
            "--out",
            str(tmp_path),
            "--scenes",
            "cabinet",
            "--modes",
            "displaced",
            "--severities",
            "none",
            "severe",
            "--radii",
            "0.1",
        ]
    )
    saved = json.loads((tmp_path / "uncertainty.json").read_text())
    assert saved["synthetic"] is True and saved["mode"] == "quick"
    markdown = (tmp_path / "uncertainty.md").read_text()
    assert "SYNTHETIC" in markdown and "|---|" in markdown
    conditions = payload["results"]["cabinet"]["conditions"]
    assert set(conditions) == {"none/none", "displaced/severe"}
    assert conditions["displaced/severe"]["accuracy"] > conditions["none/none"]["accuracy"]
    for c in conditions.values():
        assert set(c["policies"]) == {"r=0", "u r=0.1", "uniform r=0.1"}
        for policy in c["policies"]:
            p = c["policies"][policy]
            assert 0.0 <= p["collision_rate"] <= 1.0 and 0.0 <= p["success_rate"] <= 1.0 and p["path_length_mean"] > 0
    assert payload["results"]["cabinet"]["exact"]["normalized_dfd_mean"] == 0.0
    for name in ("uncertainty_cabinet.npz", "cabinet_uncertainty.png", "uncertainty_summary.png"):
        assert (tmp_path / name).stat().st_size > 1000


def test_uncertainty_aware_field_hook_scales_to_user_units(x64, rng):
    obstacle = sphere([0.0, 0.0, 0.0], 0.3)
    points, u = rng.uniform(-1, 1, (50, 3)), rng.uniform(0, 1, 50)
    assert uncertainty_aware_field(obstacle, points, u, UncertaintyConfig(radius=0.0)) is obstacle
    scale = 2.5
    hooked = uncertainty_aware_field(obstacle, points, u, UncertaintyConfig(radius=0.04, bandwidth=0.1), scale=scale)
    manual = inflate(obstacle, uncertainty_field(points, u, 0.1 * scale), 0.04 * scale)
    x = jnp.asarray(rng.uniform(-1, 1, (20, 3)))
    np.testing.assert_allclose(np.asarray(hooked(x)), np.asarray(manual(x)), rtol=0, atol=KERNEL_TOLERANCE)
