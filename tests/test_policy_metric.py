"""Metric modulation: Sherman–Morrison equals the dense solve and the QP minimiser; the
weight never overflows or NaNs (f < 0, f = 0, zero gradient); 10^6 states stay finite; the
approach-only metric blocks approach like the paper's and lets departure pass."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from vger_jax.policy import (
    PolicyConfig,
    blow_up,
    blow_up_logit,
    box,
    make_policy,
    metric_tensor,
    modulate,
    modulation_weight,
    qp_objective,
    qp_velocity,
    sphere,
    union,
)

SHERMAN_MORRISON_ATOL = 1e-10  # float64, f_blow <= 1e4 (cond(G) <= 1e4)
QP_STATIONARITY_ATOL = 1e-9  # float64 gradient of the QP objective at its minimiser
WEIGHT_RTOL = 1e-12  # float64 log-domain sigmoid vs the direct formula where it is finite
# approach-only vs its limits, float64: |m(s) - min(s, 0)| <= (delta |v|)^2 / (4 |s|) for |s| >> delta |v|
SIDES_ATOL = 1e-12


@struct.dataclass
class Shifted:
    """A field that goes negative (like a SIREN that undershoots): base(x) - offset."""

    base: object
    offset: float

    def __call__(self, x):
        return self.base(x) - self.offset


@struct.dataclass
class Constant:
    """A field with zero gradient everywhere."""

    value: float

    def __call__(self, x):
        return jnp.full(x.shape[:-1], self.value, x.dtype) + 0.0 * x[..., 0]


def _scene():
    return union(sphere([0.0, 0.0, 0.0], 0.3), box([0.6, 0.4, 0.0], [0.1, 0.2, 0.3]))


def test_sherman_morrison_equals_dense_solve(x64, rng):
    policy = make_policy(_scene(), [1.0, 0.2, 0.1])
    x = rng.uniform(-1.0, 1.2, (4000, 3))

    @jax.jit
    def evaluate(policy, x):
        f = policy.field(x)
        G = metric_tensor(policy, x)
        v = policy(x)
        stationarity = jax.vmap(jax.grad(qp_objective, argnums=2))(G, policy.base(x), v)
        return blow_up(f, policy.k, policy.beta, policy.eps), v, qp_velocity(policy, x), stationarity, G

    fb, v, v_qp, stationarity, G = map(np.asarray, evaluate(policy, jnp.asarray(x)))
    keep = (fb > 1e-3) & (fb < 1e4)  # a range where the modulation matters and G is well conditioned
    assert keep.sum() > 100
    np.testing.assert_allclose(v[keep], v_qp[keep], atol=SHERMAN_MORRISON_ATOL)
    # The policy's velocity is the QP's stationary point: G v - g_base = 0.
    assert np.abs(stationarity[keep]).max() < QP_STATIONARITY_ATOL
    G = G[keep]
    np.testing.assert_allclose(G, np.swapaxes(G, -1, -2), atol=0)
    assert np.all(np.linalg.eigvalsh(G) >= 1.0 - 1e-9)  # I + PSD rank one (eigvalsh rounding ~ 1e-16 |G|)


def test_weight_matches_paper_formula_where_finite(x64):
    f = jnp.logspace(-3, 0, 200)
    k, beta, eps = jnp.asarray(20.0), jnp.asarray(100.0), jnp.asarray(1e-8)
    fb = k / (f + eps) ** 4 * jnp.exp(-beta * f)
    np.testing.assert_allclose(modulation_weight(f, k, beta, eps), fb / (1 + fb), rtol=WEIGHT_RTOL)
    np.testing.assert_allclose(blow_up(f, k, beta, eps), fb, rtol=1e-10)


def test_weight_is_safe_in_float32():
    k, beta, eps = jnp.float32(20.0), jnp.float32(100.0), jnp.float32(1e-8)
    f = jnp.array([-1e3, -1.0, -1e-8, 0.0, 1e-30, 1e-8, 1e-3, 0.1, 1.0, 1e6, 3e38], jnp.float32)
    w = modulation_weight(f, k, beta, eps)
    dw = jax.vmap(jax.grad(lambda f: modulation_weight(f, k, beta, eps)))(f)
    assert np.all(np.isfinite(np.asarray(w))) and np.all(np.isfinite(np.asarray(dw)))
    assert np.all(np.asarray(w[:6]) == 1.0)  # on / inside the surface: the normal is blocked
    assert float(w[-2]) == 0.0
    assert np.all(np.isfinite(np.asarray(blow_up(f, k, beta, eps))))
    assert np.all(np.isfinite(np.asarray(blow_up_logit(f[:-1], k, beta, eps))))  # -inf only past f ~ 1e36
    # Huge k still cannot overflow f_blow (capped) nor w.
    big = jnp.float32(1e30)
    assert np.isfinite(float(blow_up(jnp.float32(0.0), big, beta, eps)))
    assert float(modulation_weight(jnp.float32(0.0), big, beta, eps)) == 1.0


def test_negative_and_flat_fields_give_finite_velocities():
    goal = jnp.array([1.0, 0.0, 0.0])
    x = jnp.array([[0.0, 0.0, 0.0], [0.3, 0.0, 0.0], [0.1, 0.1, 0.0], [-0.5, 0.0, 0.0]], jnp.float32)
    for field in (Shifted(sphere([0.0, 0.0, 0.0], 0.3), 0.05), Constant(0.0), Constant(-1.0)):
        policy = make_policy(field, goal)
        v = policy(x)
        jac = jax.jit(jax.vmap(jax.jacobian(policy)))(x)
        assert np.all(np.isfinite(np.asarray(v))) and np.all(np.isfinite(np.asarray(jac)))
    # A zero gradient means no normal to block: the base velocity passes unchanged.
    flat = make_policy(Constant(0.0), goal)
    np.testing.assert_allclose(flat(x), flat.base(x), atol=0)


def test_modulation_removes_normal_motion_at_the_surface():
    policy = make_policy(sphere([0.0, 0.0, 0.0], 0.3), [1.0, 0.0, 0.0])
    x = jnp.array([-0.3, 0.0, 0.0])  # exactly on the surface, heading straight in
    v = policy(x)
    assert float(jnp.abs(v[0])) < 1e-6  # the normal (x) component is gone
    x = jnp.array([-0.3, 1e-3, 0.0]) / jnp.linalg.norm(jnp.array([-0.3, 1e-3, 0.0])) * 0.3005
    v = policy(x)
    normal = x / jnp.linalg.norm(x)
    assert abs(float(v @ normal)) < 1e-3 * float(jnp.linalg.norm(policy.base(x)))


def test_approach_only_blocks_approach_and_passes_departure(x64, rng):
    from vger_jax.policy.metric import SIDE_SOFTNESS

    u = jnp.asarray(rng.normal(size=(4096, 3)))
    u = u / jnp.linalg.norm(u, axis=-1, keepdims=True)
    v = jnp.asarray(rng.normal(size=(4096, 3)))
    w = jnp.asarray(rng.uniform(0.0, 1.0, 4096))
    s = jnp.sum(u * v, -1)
    both, approach = modulate(v, u, w, "both"), modulate(v, u, w, "approach")
    s_out = jnp.sum(u * approach, -1)
    # Never more approach than the input, and never less than the paper's metric leaves.
    assert bool(jnp.all(s_out >= s - SIDES_ATOL))
    assert bool(jnp.all(s_out >= jnp.sum(u * both, -1) - SIDES_ATOL))
    # Only the normal component changes.
    tangential = lambda a: a - jnp.sum(u * a, -1, keepdims=True) * u
    np.testing.assert_allclose(tangential(approach), tangential(v), atol=SIDES_ATOL)
    # Far from s = 0 it is the one-sided projection: all of w removed when approaching, none
    # when leaving, to (delta |v|)^2 / (4 |s|).
    speed2 = jnp.sum(v * v, -1)
    bound = SIDE_SOFTNESS**2 * speed2 / (4.0 * jnp.abs(s)) + SIDES_ATOL
    clear = jnp.abs(s) > 0.5 * jnp.sqrt(speed2)
    expected = jnp.where(s < 0, s * (1.0 - w), s)
    assert bool(jnp.all((jnp.abs(s_out - expected) <= bound) | ~clear))
    # At s = 0 it pushes out by w delta |v| / 2; with w = 0 it is the identity.
    v0 = jnp.array([1.0, 0.0, 0.0])
    n = jnp.array([0.0, 0.0, 1.0])
    assert float(modulate(v0, n, jnp.asarray(1.0), "approach")[2]) == pytest.approx(SIDE_SOFTNESS / 2, rel=1e-9)
    np.testing.assert_array_equal(modulate(v, u, jnp.zeros(4096), "approach"), v)
    # Finite gradients at v = 0 (the goal) and at s = 0.
    for v_at in (jnp.zeros(3), v0):
        jac = jax.jacfwd(lambda a: modulate(a, n, jnp.asarray(0.7), "approach"))(v_at)
        assert bool(jnp.all(jnp.isfinite(jac)))
    with pytest.raises(ValueError, match="sides"):
        modulate(v, u, w, "away")


def test_approach_only_policy_leaves_a_surface_the_paper_metric_holds_it_to():
    ball = sphere([0.0, 0.0, 0.0], 0.3)
    # A base that points straight away from the ball at a state 0.02 from its surface.
    x = jnp.array([0.32, 0.0, 0.0])
    paper = make_policy(ball, [2.0, 0.0, 0.0])
    leaving = paper.replace(sides="approach")
    assert float(paper(x)[0]) < 1e-3 * float(paper.base(x)[0])  # the two-sided metric holds it
    from vger_jax.policy.metric import SIDE_SOFTNESS

    ratio = float(leaving(x)[0]) / float(paper.base(x)[0])  # departure passes (+ w (sqrt(1 + d^2) - 1) / 2)
    assert 1.0 <= ratio <= 1.0 + SIDE_SOFTNESS**2 / 4 + 1e-6
    towards = paper.with_goal(jnp.array([-2.0, 0.0, 0.0]))
    blocked = float(towards.replace(sides="approach")(x)[0])  # all approach removed, at most d^2 / 4 out
    assert 0.0 <= blocked <= (SIDE_SOFTNESS**2 / 4 + 1e-6) * abs(float(towards.base(x)[0]))
    with pytest.raises(ValueError, match="two-sided"):
        metric_tensor(leaving, x)


def test_million_states_including_exact_surface_points_are_finite(rng):
    """10^6 random states in chunks: uniform in the box, exactly on the sphere (f = 0 in
    float32 for the axis points), at its centre (zero gradient) and at the goal."""
    field = sphere([0.0, 0.0, 0.0], 0.25)
    config = PolicyConfig(max_speed=1.0)
    policy = make_policy(field, [0.8, 0.1, 0.0], config=config)
    evaluate = jax.jit(lambda p, x: p(x))
    special = np.array(
        [[0.25, 0, 0], [-0.25, 0, 0], [0, 0.25, 0], [0, 0, -0.25], [0, 0, 0], [0.8, 0.1, 0.0]], np.float32
    )
    total, worst = 0, 0.0
    chunk = 200_000
    for i in range(5):
        n_surface = chunk // 2
        d = rng.normal(size=(n_surface, 3))
        surface = 0.25 * d / np.linalg.norm(d, axis=-1, keepdims=True)
        box_points = rng.uniform(-1.0, 1.0, (chunk - n_surface - len(special), 3))
        x = jnp.asarray(np.concatenate([special, surface, box_points]), jnp.float32)
        v = np.asarray(evaluate(policy, x))
        assert np.all(np.isfinite(v)), f"non-finite velocity in chunk {i}"
        worst = max(worst, float(np.linalg.norm(v, axis=-1).max()))
        total += len(x)
    assert total == 1_000_000
    assert worst <= config.max_speed * (1 + 1e-6)  # modulation only removes speed


def test_make_policy_validation():
    field = sphere([0.0, 0.0, 0.0], 0.3)
    with pytest.raises(ValueError, match="shape"):
        make_policy(field, [1.0, 0.0])
    with pytest.raises(ValueError, match="finite"):
        make_policy(field, [np.nan, 0.0, 0.0])
    with pytest.raises(ValueError, match="k"):
        make_policy(field, [1.0, 0.0, 0.0], config=PolicyConfig(k=-1.0))
    with pytest.raises(TypeError):
        make_policy(object(), [1.0, 0.0, 0.0])


def test_policy_parameters_follow_goal_dtype(x64):
    policy = make_policy(sphere([0.0, 0.0, 0.0], 0.3), jnp.array([1.0, 0.0, 0.0]))
    assert policy.k.dtype == policy.beta.dtype == jnp.float64
    assert policy(jnp.zeros(3) + 0.5).dtype == jnp.float64
