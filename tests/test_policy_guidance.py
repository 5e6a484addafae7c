"""Geodesic guidance: fast-marching reference distances, a concave obstacle the paper's policy
stalls at, a goal next to a plane, unreachable goals, finite velocities everywhere, the
policy's frame (similarity invariance), goal batches without recompilation, and float64
finite-difference gradients through guided rollouts."""

import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from _cup import CUP_GOAL, CUP_STARTS, HI, LO, cup_field
from vger_jax.policy import fields as F
from vger_jax.policy import make_policy, rollout
from vger_jax.policy.guidance import (
    GoalUnreachableError,
    GuidanceConfig,
    geodesic_guidance,
    guidance_batch,
    guidance_clearance,
    guidance_grid,
    half_weight_distance,
    make_guided_policy,
)
from vger_jax.policy.metric import PolicyConfig, modulation_weight

FMM_TOL = 0.03  # relative error of the fast-marching distance vs the analytic path length (64^3 grid, 2nd order)
SIMILARITY_TOL = 2e-5  # float32 trajectories of a scene scaled by 7.3 and shifted, in its normalised units
FD_STEP, FD_RTOL, FD_ATOL = 1e-6, 1e-5, 1e-9  # float64 central differences
FAR_SKIP_RTOL = 2e-6  # float32: one expression compiled in two programs (fusion, FMA; measured 5.5e-7)


def test_half_weight_rule():
    f = half_weight_distance(20.0, 100.0, 1e-8)
    assert abs(float(modulation_weight(jnp.asarray(f), 20.0, 100.0, 1e-8)) - 0.5) < 1e-6
    assert 0.115 < f < 0.117  # solved by hand: log 20 - 4 log f = 100 f at f = 0.1161
    assert guidance_clearance(20.0, 100.0, 1e-8, GuidanceConfig(margin=0.02, inflation=0.01)) == pytest.approx(f + 0.03)
    assert guidance_clearance(20.0, 100.0, 1e-8, GuidanceConfig(clearance=0.2)) == 0.2


def test_fast_marching_against_analytic_paths(x64):
    # Free space: D is the Euclidean distance. Around an (inflated) sphere: two tangents and an arc.
    R, r, L = 0.3, 0.1, 0.9
    ball = F.sphere((0.0, 0.0, 0.0), R)
    grid = guidance_grid(ball, (-1.2,) * 3, (1.2,) * 3, resolution=64, dtype=jnp.float64)
    g = geodesic_guidance(grid, (L, 0.0, 0.0), r=r, config=GuidanceConfig(relax_goal=False), dtype=jnp.float64)
    Ri = R + r
    around = 2.0 * np.sqrt(L**2 - Ri**2) + Ri * (np.pi - 2.0 * np.arccos(Ri / L))
    d_far = float(g.geodesic_distance(jnp.array([-L, 0.0, 0.0])))
    assert abs(d_far - around) <= FMM_TOL * around, (d_far, around)
    # A point with a straight line of sight to the goal (passes well clear of the ball).
    p = np.array([0.9, 0.9, 0.6])
    d_free = float(g.geodesic_distance(jnp.asarray(p)))
    euclid = float(np.linalg.norm(p - np.array([L, 0, 0])))
    assert abs(d_free - euclid) <= FMM_TOL * euclid + 0.01, (d_free, euclid)


def test_concave_obstacle_paper_stalls_guided_reaches():
    cup = cup_field()
    paper = rollout(make_policy(cup, CUP_GOAL), CUP_STARTS, steps=1200, dt=0.01, goal_tolerance=0.02)
    guided_policy = make_guided_policy(cup, CUP_GOAL, lower=LO, upper=HI)
    guided = rollout(guided_policy, CUP_STARTS, steps=1200, dt=0.01, goal_tolerance=0.02)
    assert not np.any(np.asarray(paper.reached)), "the paper's policy should stall inside the cup"
    assert np.all(np.asarray(guided.reached))
    signed = np.asarray(cup.signed(guided.trajectories))
    assert signed.min() > 0.05  # no contact: it stays out by most of r
    # Path length against the straight line around the cup (a lower bound of the geodesic).
    assert np.all(np.asarray(guided.path_length) < 1.6 * 2.0 * np.sqrt(1.0 + 0.55**2))


def test_starts_inside_r_leave_the_band_with_the_approach_only_metric():
    # Starts 0.05-0.07 from the cup (r = 0.136): inside it against its bottom and walls, and
    # behind its bottom. The map points out of the band; the paper's two-sided metric removes
    # that outward velocity and they stall; approach only lets them out and round to the goal.
    cup = cup_field()
    starts = np.array([[0.2, 0.03, 0.05], [0.0, 0.35, -0.1], [-0.2, -0.34, 0.1]])
    assert np.all(np.asarray(cup(jnp.asarray(starts))) < 0.5 * guidance_clearance(20.0, 100.0))
    out = {}
    for sides in ("both", "approach"):
        policy = make_guided_policy(cup, CUP_GOAL, lower=LO, upper=HI, guidance=GuidanceConfig(metric_sides=sides))
        assert policy.sides == sides
        out[sides] = rollout(policy, starts, steps=1500, dt=0.01, goal_tolerance=0.02)
    assert not np.any(np.asarray(out["both"].reached))
    assert np.all(np.asarray(out["approach"].reached))
    # Leaving the band never takes it closer to the cup than it started.
    signed = np.asarray(cup.signed(out["approach"].trajectories))
    assert np.all(signed.min(axis=1) >= signed[:, 0] - 1e-3)
    assert GuidanceConfig().metric_sides == "approach"
    with pytest.raises(ValueError, match="metric_sides"):
        GuidanceConfig(metric_sides="away")


def test_goal_5cm_above_plane_reached_without_contact():
    floor = F.plane((0.0, 0.0, 1.0), 0.0)
    goal = np.array([0.1, -0.05, 0.05])
    starts = np.array([[0.6, 0.3, 0.8], [-0.6, 0.2, 0.4], [0.2, -0.7, 0.15]])
    policy = make_guided_policy(floor, goal, lower=(-1, -1, -0.2), upper=(1, 1, 1.2))
    assert float(policy.relax_radius) > 0
    result = rollout(policy, starts, steps=1500, dt=0.01, goal_tolerance=0.01)
    assert np.all(np.asarray(result.reached))
    assert float(np.asarray(floor.signed(result.trajectories)).min()) > 0.03  # never touches the plane
    # The paper's metric stops short of such a goal (the guarantee the relaxation lifts).
    paper = rollout(make_policy(floor, goal), starts, steps=1500, dt=0.01, goal_tolerance=0.01)
    assert not np.any(np.asarray(paper.reached))


def _hollow_box(h=0.4, t=0.05):
    plates = []
    for axis in range(3):
        for sign in (-1, 1):
            c = np.zeros(3)
            c[axis] = sign * h
            e = np.full(3, h + t)
            e[axis] = t
            plates.append(F.box(c, e))
    return F.union(plates)


def test_enclosed_goal_and_goal_inside_are_clear_errors():
    shell = _hollow_box()
    policy = make_guided_policy(shell, (0.0, 0.0, 0.0), lower=LO, upper=HI)  # the cavity itself is fine
    with pytest.raises(GoalUnreachableError, match="no start can reach"):
        rollout(policy, np.array([[1.0, 1.0, 1.0], [-1.0, 0.9, 0.0]]), steps=10)
    with pytest.raises(GoalUnreachableError, match="no start can reach"):
        make_guided_policy(shell, (0.0, 0.0, 0.0), lower=LO, upper=HI, starts=[[1.0, 1.0, 1.0]])
    with pytest.raises(GoalUnreachableError, match="inside an obstacle"):
        make_guided_policy(cup_field(), (0.3, 0.0, 0.0), lower=LO, upper=HI)  # inside the cup's bottom


def test_velocities_finite_everywhere():
    cup = cup_field()
    policy = make_guided_policy(cup, CUP_GOAL, lower=LO, upper=HI)
    rng = np.random.default_rng(0)
    x = rng.uniform(-2.0, 2.0, (20_000, 3))  # inside and outside the grid
    x[:2000, 0] = 0.3 + rng.uniform(-0.05, 0.05, 2000)  # inside the cup's bottom (blocked)
    x[2000:4000, 0] = 0.35  # on its outer face
    x[2000:4000, 1:] = rng.uniform(-0.5, 0.5, (2000, 2))
    x[4000] = CUP_GOAL  # at the goal
    v = np.asarray(jax.jit(lambda p, y: p(y))(policy, jnp.asarray(x, jnp.float32)))
    assert np.all(np.isfinite(v))
    jac = np.asarray(jax.jit(lambda p, y: jax.vmap(jax.jacfwd(p))(y))(policy, jnp.asarray(x[:4001:20], jnp.float32)))
    assert np.all(np.isfinite(jac))
    blocked = np.asarray(policy.base.has_answer(jnp.asarray(x[:2000], jnp.float32)))
    assert blocked.mean() > 0.5  # blocked cells get the map's answer (out, then to the goal)


def test_similarity_invariance_scaled_scene():
    # One scene in its normalised frame, seen in two world frames: identity, and x 7.3 + shift.
    scene_n = cup_field()
    scale, shift = 7.3, np.array([3.0, -2.0, 11.0])
    base_field = F.framed_field(scene_n, np.zeros(3), 1.0)
    big_field = F.framed_field(scene_n, shift, scale)
    starts_n = CUP_STARTS
    runs = []
    for field, s, c in ((base_field, 1.0, np.zeros(3)), (big_field, scale, shift)):
        guided = make_guided_policy(field, c + s * CUP_GOAL, lower=c + s * LO, upper=c + s * HI)
        paper = make_policy(field, jnp.asarray(c + s * CUP_GOAL, jnp.float32))
        out = [
            rollout(p, jnp.asarray(c + s * starts_n, jnp.float32), steps=400, dt=0.01, goal_tolerance=0.02)
            for p in (guided, paper)
        ]
        runs.append([((np.asarray(o.trajectories) - c) / s, np.asarray(o.reached_step)) for o in out])
    for (t1, r1), (t2, r2) in zip(*runs):
        assert np.max(np.abs(t1 - t2)) <= SIMILARITY_TOL, np.max(np.abs(t1 - t2))
        np.testing.assert_array_equal(r1, r2)
    # The world-frame option keeps the old behaviour: constants in world units.
    old = make_policy(big_field, jnp.asarray(shift + scale * CUP_GOAL, jnp.float32), config=PolicyConfig(frame="world"))
    assert float(old.frame_scale) == 1.0


def test_new_goal_rebuilds_map_without_recompiling_and_batches():
    cup = cup_field()
    policy = make_guided_policy(cup, CUP_GOAL, lower=LO, upper=HI)
    starts = jnp.asarray(CUP_STARTS, jnp.float32)
    rollout(policy, starts, steps=50, dt=0.01)
    count = sys.modules["vger_jax.policy.rollout"]._TRACE_COUNT[0]
    other = policy.with_goal(jnp.array([0.0, 1.0, 0.5]))
    assert not np.allclose(np.asarray(other.base.distance), np.asarray(policy.base.distance))  # a new map
    assert np.allclose(np.asarray(other.base.map_goal), [0.0, 1.0, 0.5])
    rollout(other, starts, steps=50, dt=0.01)
    assert sys.modules["vger_jax.policy.rollout"]._TRACE_COUNT[0] == count, "a new goal recompiled the rollout"
    with pytest.raises(TypeError, match="traced goal"):
        jax.jit(lambda g: policy.base.with_goal(g).goal)(jnp.zeros(3))
    goals = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.5], [0.0, -1.0, -0.5]])
    batch = guidance_batch(policy.base, goals)
    results = jax.vmap(
        lambda b: rollout(
            policy.replace(base=b, relax_radius=b.relax_radius), starts, steps=1200, dt=0.01, goal_tolerance=0.02
        )
    )(batch)
    assert np.asarray(results.reached).all()
    finals = np.asarray(results.trajectories)[:, :, -1]
    assert np.all(np.linalg.norm(finals - goals[:, None], axis=-1) <= 0.021)


def _loss(result):
    traj = result.trajectories
    return jnp.mean(jnp.sum((traj - jnp.array([0.2, 0.3, -0.1])) ** 2, -1)) + jnp.sum(result.path_length)


@pytest.mark.parametrize("sides", ["both", "approach"])
def test_fd_gradients_with_guidance(x64, sides):
    cup = cup_field()
    grid = guidance_grid(cup, LO, HI, resolution=32, dtype=jnp.float64)
    base = geodesic_guidance(grid, CUP_GOAL, dtype=jnp.float64)
    policy = make_policy(cup, jnp.asarray(CUP_GOAL), base=base).replace(relax_radius=base.relax_radius, sides=sides)

    def fun(p):
        b = policy.base.with_goal_fixed_map(p["goal"])
        b = b.replace(attractor=b.attractor.replace(gain=p["gain"], max_speed=p["max_speed"]))
        pol = policy.replace(base=b, k=p["k"], beta=p["beta"])
        return _loss(rollout(pol, p["start"], steps=80, dt=0.02, goal_tolerance=0.0))

    # On its way round the cup; close to its side wall (where k and beta act); ending near
    # the goal (where the goal acts through the blend).
    params = {
        "start": jnp.array([[-1.0, 0.12, 0.07], [-0.1, 0.58, 0.05], [0.9, 0.5, 0.2]]),
        "goal": jnp.asarray(CUP_GOAL),
        "k": policy.k,
        "beta": policy.beta,
        "gain": base.attractor.gain,
        "max_speed": base.attractor.max_speed,
    }
    grad = jax.jit(jax.grad(fun))(params)
    f_jit = jax.jit(fun)
    for i, name in enumerate(params):
        d = jax.random.normal(jax.random.PRNGKey(i), jnp.shape(params[name]), jnp.float64)
        analytic = float(jnp.vdot(grad[name], d))
        shifted = lambda h: f_jit({**params, name: params[name] + h * d})
        numeric = (float(shifted(FD_STEP)) - float(shifted(-FD_STEP))) / (2 * FD_STEP)
        assert np.isfinite(analytic)
        assert abs(analytic - numeric) <= FD_ATOL + FD_RTOL * abs(numeric), (name, analytic, numeric)
        assert abs(analytic) > 1e-7, f"{name} does not influence the loss"


def test_closest_approach_and_field_error_margin():
    from vger_jax.metrics.trajectory import closest_approach
    from vger_jax.policy.guidance import field_error_margin

    rng = np.random.default_rng(1)
    pts = rng.normal(size=(500, 3))
    pts_nan = np.concatenate([pts, np.full((3, 3), np.nan)])
    traj = rng.normal(size=(4, 7, 3))
    brute = np.linalg.norm(traj[:, :, None] - pts[None, None], axis=-1).min(axis=(1, 2))
    np.testing.assert_allclose(closest_approach(traj, pts_nan), brute, rtol=0, atol=1e-12)
    # A field that over-reads by 0.03 near the points: the margin finds it (quantile 0.95 of 0.03).
    cloud = F.point_cloud_distance(pts)
    over = lambda x: cloud(x) + 0.03
    margin = field_error_margin(over, pts, band=0.1, n_queries=2000)
    assert abs(margin["margin"] - 0.03) < 1e-5
    assert field_error_margin(cloud, pts, band=0.1, n_queries=2000)["margin"] < 1e-5


def test_grid_sampling_skips_the_network_only_where_the_udf_is_its_distance_grid():
    """A UDF with a far-field distance grid (the quick preset's): where the blend weight is 1
    the field is the grid alone, so the guidance grid takes that value without the network —
    the same numbers (to float32 rounding) as evaluating the field everywhere, directly and through the wrappers."""
    from vger_jax.policy.guidance import _far_value, has_far_value
    from vger_jax.udf import UDFConfig, init_udf
    from vger_jax.udf.grid import distance_grid

    rng = np.random.default_rng(0)
    pts = rng.normal(size=(400, 3))
    pts = 0.5 * pts / np.linalg.norm(pts, axis=1, keepdims=True)  # a sphere of radius 0.5 (normalised)
    config = UDFConfig(width=16, hidden_layers=1, far_field="grid", grid_resolution=24)
    grid = jnp.asarray(distance_grid(pts, config.grid_resolution, config.grid_half_width))
    udf = init_udf(jax.random.key(0), config).replace(
        grid=grid, center=jnp.asarray([0.3, -0.1, 2.0]), scale=jnp.asarray(1.7)
    )
    assert has_far_value(udf) and not has_far_value(F.sphere((0.0, 0.0, 0.0), 0.5))
    lo, hi = np.array([0.3, -0.1, 2.0]) - 1.7 * 1.2, np.array([0.3, -0.1, 2.0]) + 1.7 * 1.2
    from vger_jax.cloud import Similarity
    from vger_jax.scenes import field_in_normalized_frame

    seen = field_in_normalized_frame(udf, Similarity(center=np.array([0.1, 0.2, 0.3]), scale=0.8))
    framed = F.framed_field(udf, np.array([1.0, 0.0, 0.0]), 2.0)  # a UDF seen at twice its size
    boxes = (lo, hi), ((lo - 0.1) / 0.8, (hi - 0.3) / 0.8), (1.0 + 2.0 * lo, 1.0 + 2.0 * hi)
    for field, (a, b) in zip((udf, seen, framed), boxes):
        fast = guidance_grid(field, a, b, resolution=20)
        slow = guidance_grid(field, a, b, resolution=20, skip_far=False)
        np.testing.assert_allclose(fast.values, slow.values, rtol=FAR_SKIP_RTOL, atol=0)
    _, exact = _far_value(
        udf, jnp.asarray(guidance_grid(udf, lo, hi, resolution=20).points().reshape(-1, 3), jnp.float32)
    )
    assert 0.3 < float(np.mean(np.asarray(exact))) < 0.99  # most nodes skip the network, not all
