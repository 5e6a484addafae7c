"""The explicit SIREN value-and-gradient pass (vger_jax/udf/siren_grad.py) against float64
autodiff and finite differences, and its policy, arm-facing field and fit forms against the
library's.

Tolerances: X64_ATOL 1e-10 (float64 explicit vs float64 autodiff: the same maths, rounding
only); FD_RTOL 1e-5 (central differences, h = 1e-6, float64); F32_ATOL 5e-6 relative to the
largest entry (float32 explicit vs float32 autodiff); SINCOS_ATOL 3e-7 (|x| <= 300).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vger_jax.policy import distance_and_gradient, make_policy, rollout
from vger_jax.udf import UDFConfig, init_udf
from vger_jax.udf.siren import siren_for
from vger_jax.udf.siren_grad import (
    fused_udf,
    fused_udf_loss,
    make_fast_train_chunk,
    make_fused_train_chunk,
    nearest_distance_fused,
    nearest_distance_mm,
    policy_flops_per_state_step,
    sincos,
    siren_flops,
    siren_forward,
    siren_value_and_grad,
)
from vger_jax.udf.train import init_state, make_train_chunk, udf_loss

X64_ATOL = 1e-10
FD_RTOL = 1e-5
F32_ATOL = 5e-6
SINCOS_ATOL = 3e-7


def _udf(width=32, output="abs", layers=3):
    return init_udf(jax.random.key(0), UDFConfig(width=width, output=output, hidden_layers=layers))


def _points(n=50, seed=1, dtype=jnp.float32):
    return jnp.asarray(np.random.default_rng(seed).uniform(-1, 1, (n, 3)), dtype)


def test_sincos_accuracy():
    x = np.linspace(-300, 300, 200_001).astype(np.float32)
    s, c = sincos(jnp.asarray(x))
    x64 = x.astype(np.float64)
    assert np.abs(np.asarray(s) - np.sin(x64)).max() < SINCOS_ATOL
    assert np.abs(np.asarray(c) - np.cos(x64)).max() < SINCOS_ATOL
    ds = jax.vmap(jax.grad(lambda t: sincos(t)[0]))(jnp.asarray(x[:100]))
    np.testing.assert_allclose(np.asarray(ds), np.cos(x64[:100]), atol=SINCOS_ATOL)


@pytest.mark.parametrize("output", ["abs", "linear"])
@pytest.mark.parametrize("layers", [1, 3])
def test_value_and_grad_float64_matches_autodiff_and_fd(output, layers):
    udf = _udf(output=output, layers=layers)
    with jax.enable_x64(True):
        params = jax.tree.map(lambda a: jnp.asarray(a, jnp.float64), udf.params)
        x = _points(dtype=jnp.float64)
        kw = dict(omega0=25.0, output=output, precision="highest")
        f, g = siren_value_and_grad(params, x, **kw)
        f_ref, g_ref = jax.vmap(jax.value_and_grad(lambda p: siren_for(udf.config).apply({"params": params}, p)))(x)
        np.testing.assert_allclose(np.asarray(f), np.asarray(f_ref), atol=X64_ATOL)
        np.testing.assert_allclose(np.asarray(g), np.asarray(g_ref), atol=X64_ATOL)
        h = 1e-6
        eye = jnp.eye(3, dtype=jnp.float64)
        fd = jnp.stack(
            [(siren_forward(params, x + h * e, **kw) - siren_forward(params, x - h * e, **kw)) / (2 * h) for e in eye],
            -1,
        )
        np.testing.assert_allclose(np.asarray(g), np.asarray(fd), rtol=FD_RTOL, atol=FD_RTOL * float(jnp.abs(fd).max()))


def test_float32_and_fused_field_match_the_library():
    udf = _udf()
    x = _points()
    f0, g0 = distance_and_gradient(udf, x)
    f1, g1 = distance_and_gradient(fused_udf(udf), x)  # jax.value_and_grad through the custom JVP
    scale = float(jnp.abs(g0).max())
    np.testing.assert_allclose(np.asarray(f1), np.asarray(f0), atol=F32_ATOL)
    np.testing.assert_allclose(np.asarray(g1), np.asarray(g0), atol=F32_ATOL * scale)
    # a non-identity frame: user units in and out
    moved = udf.replace(center=jnp.array([0.3, -0.2, 0.1]), scale=jnp.float32(2.5))
    y = 2.5 * x + jnp.array([0.3, -0.2, 0.1])
    fa, ga = distance_and_gradient(moved, y)
    fb, gb = distance_and_gradient(fused_udf(moved), y)
    np.testing.assert_allclose(np.asarray(fb), np.asarray(fa), atol=F32_ATOL * 2.5)
    np.testing.assert_allclose(np.asarray(gb), np.asarray(ga), atol=F32_ATOL * scale)


def test_fused_field_parameter_gradients_match():
    udf = _udf()
    x = _points(20)
    loss = lambda p, wrap: jnp.sum(wrap(udf.replace(params=p))(x) ** 2)
    g_ref = jax.jit(jax.grad(lambda p: loss(p, lambda u: u)))(udf.params)
    g_new = jax.jit(jax.grad(lambda p: loss(p, fused_udf)))(udf.params)
    for a, b in zip(jax.tree.leaves(g_new), jax.tree.leaves(g_ref)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=F32_ATOL * float(jnp.abs(b).max()) + 1e-7)


def test_rollout_with_fused_field_matches():
    udf = _udf()
    goal = jnp.array([0.5, 0.5, 0.5])
    starts = _points(8, seed=4)
    a = rollout(make_policy(udf, goal), starts, steps=40, dt=0.01).trajectories
    b = rollout(make_policy(fused_udf(udf), goal), starts, steps=40, dt=0.01).trajectories
    np.testing.assert_allclose(np.asarray(b), np.asarray(a), atol=1e-5)


@pytest.mark.parametrize("layout", ["concat", "separate"])
def test_fused_loss_and_its_parameter_gradient_match(layout):
    config = UDFConfig(width=32)
    udf = _udf()
    s, q = _points(40, 5), _points(40, 6)
    t = jnp.abs(q[:, 0]) * 0.1
    ref = jax.jit(jax.value_and_grad(lambda p, *a: udf_loss(p, siren_for(config), config, *a), has_aux=True))
    new = jax.jit(jax.value_and_grad(lambda p, *a: fused_udf_loss(p, config, *a, layout), has_aux=True))
    (l0, a0), g0 = ref(udf.params, s, q, t)
    (l1, a1), g1 = new(udf.params, s, q, t)
    np.testing.assert_allclose(np.asarray(a1), np.asarray(a0), rtol=1e-5)
    for a, b in zip(jax.tree.leaves(g1), jax.tree.leaves(g0)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-4 * float(jnp.abs(b).max()))


def test_fused_train_chunk_follows_the_library_chunk():
    from vger_jax.udf.sampling import sample_chunk
    from vger_jax.udf.targets import brute_targets

    config = UDFConfig(n_points=64, surface_batch=32, width=32, steps=6, steps_per_chunk=6)
    points = _points(64, 7)
    batches = sample_chunk(points, config, jnp.int32(0), 6)
    targets = brute_targets(batches.queries, points)
    _, ref = make_train_chunk(config)(init_state(config), batches, targets)
    _, new = make_fused_train_chunk(config)(init_state(config), batches, targets)
    np.testing.assert_allclose(np.asarray(new), np.asarray(ref), rtol=1e-4)


@pytest.mark.parametrize(
    "loss, layout, targets",
    [("fused", "concat", "direct"), ("library", "concat", "direct"), ("fused", "separate", "mm")],
)
def test_fast_train_chunk_follows_the_library_chunk(loss, layout, targets):
    """In-step targets: the same run as the library chunk given brute_targets per chunk
    (losses rtol 1e-4, as above; parameters to 1e-4 of their largest entry)."""
    from vger_jax.udf.sampling import sample_chunk
    from vger_jax.udf.targets import brute_targets

    config = UDFConfig(n_points=64, surface_batch=32, width=32, steps=6, steps_per_chunk=6)
    points = _points(64, 7)
    batches = sample_chunk(points, config, jnp.int32(0), 6)
    s_ref, ref = make_train_chunk(config)(init_state(config), batches, brute_targets(batches.queries, points))
    s_new, new = make_fast_train_chunk(config, loss=loss, layout=layout, targets=targets)(
        init_state(config), batches, points
    )
    np.testing.assert_allclose(np.asarray(new), np.asarray(ref), rtol=1e-4)
    for a, b in zip(jax.tree.leaves(s_new.params), jax.tree.leaves(s_ref.params)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-4 * float(jnp.abs(b).max()))
    assert int(s_new.step) == 6
    with pytest.raises(ValueError, match="targets"):
        make_fast_train_chunk(config, targets="kdtree")


def test_in_step_targets_are_exact():
    """Both in-step target functions against float64 brute force (float32 rounding: 3e-7),
    near-duplicate points included (where a single matmul-ranked candidate would err)."""
    rng = np.random.default_rng(3)
    base = rng.uniform(-1, 1, (200, 3))
    points = np.concatenate([base, base[:80] + 1e-4 * rng.standard_normal((80, 3))]).astype(np.float32)
    queries = np.concatenate(
        [points[:60], points[:60] + 0.003 * rng.standard_normal((60, 3)), rng.uniform(-1.5, 1.5, (60, 3))]
    ).astype(np.float32)
    d64 = np.sqrt(((queries[:, None].astype(np.float64) - points[None].astype(np.float64)) ** 2).sum(-1)).min(1)
    q, p = jnp.asarray(queries), jnp.asarray(points)
    for fn in (nearest_distance_fused, nearest_distance_mm):
        np.testing.assert_allclose(np.asarray(jax.jit(fn)(q, p)), d64, rtol=0, atol=3e-7, err_msg=fn.__name__)


def test_fused_field_keeps_the_distance_grid():
    from vger_jax.udf.grid import distance_grid

    rng = np.random.default_rng(5)
    cloud = rng.uniform(-0.5, 0.5, (300, 3))
    config = UDFConfig(width=32, far_field="grid", grid_resolution=16)
    udf = init_udf(jax.random.key(0), config)
    udf = udf.replace(grid=jnp.asarray(distance_grid(cloud, 16, config.grid_half_width), jnp.float32))
    x = _points(64, 8) * 1.05
    f0, g0 = distance_and_gradient(udf, x)
    f1, g1 = distance_and_gradient(fused_udf(udf), x)
    np.testing.assert_allclose(np.asarray(f1), np.asarray(f0), atol=F32_ATOL)
    np.testing.assert_allclose(np.asarray(g1), np.asarray(g0), atol=F32_ATOL * float(jnp.abs(g0).max()))
    # the grid matters at these points: the SIREN alone reads otherwise
    assert float(jnp.abs(f0 - udf.network(x)).max()) > 1e-2


def test_flop_counts():
    c = siren_flops(3, 256, 3)
    # forward: 3·256 + 2·256² + 256 multiply-adds; backward: 256² · 2 + 256·3
    assert c["forward_matmul_flops"] == 2 * (3 * 256 + 2 * 256 * 256 + 256)
    assert c["backward_matmul_flops"] == 2 * (3 * 256 + 2 * 256 * 256)
    assert c["trig_evaluations"] == 2 * 3 * 256
    p = policy_flops_per_state_step()
    assert 530_000 < p["flops_per_state_step_excluding_trig"] < 532_000
    # the XLA count of the explicit pass agrees with the hand count to within its elementwise ops
    udf = init_udf(jax.random.key(0))
    x = jnp.zeros((64, 3), jnp.float32)
    fn = jax.jit(lambda p, y: siren_value_and_grad(p, y))
    cost = fn.lower(udf.params, x).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    assert cost["flops"] / 64 >= c["matmul_flops"]
