"""jax.grad of rollout losses w.r.t. start, goal, k, beta, base-DS parameters and field
parameters (analytic sphere and a small flax network), against central finite differences
in float64, along random directions; also under vmap, RK4 and remat."""

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from vger_jax.numerics import safe_norm
from vger_jax.policy import PolicyConfig, learned_base_ds, make_policy, rollout, sphere

FD_STEP = 1e-6  # central-difference step (float64)
FD_RTOL = 1e-6  # relative error of a directional derivative vs its central difference
FD_ATOL = 1e-9  # absolute floor for derivatives that are ~0
VMAP_ATOL = 1e-12  # per-start gradients under vmap vs one start at a time
START = (-1.0, 0.15, 0.05)  # passes ~0.1 from the sphere, where the metric acts
GOAL = (1.0, 0.0, 0.0)


class TinyNet(nn.Module):
    @nn.compact
    def __call__(self, x):
        h = jnp.tanh(nn.Dense(16)(x))
        return nn.Dense(1)(h)[..., 0]


@struct.dataclass
class NetField:
    """A learned field: sphere distance plus a bounded network correction (flax params)."""

    params: dict

    def __call__(self, x):
        return safe_norm(x) - 0.3 + 0.05 * jnp.tanh(TinyNet().apply({"params": self.params}, x))


def _loss(result):
    """Mixes every output that a user might optimise."""
    traj = result.trajectories
    return (
        jnp.mean(jnp.sum((traj - jnp.array([0.2, 0.3, -0.1])) ** 2, -1))
        + jnp.sum(result.path_length)
        - 3.0 * jnp.sum(result.min_distance)
    )


def _run(policy, start, **kw):
    kw = {"steps": 60, "dt": 0.03, "goal_tolerance": 0.0, **kw}  # tolerance 0: no mask switch
    return _loss(rollout(policy, start, **kw))


def _directions(params, key, only=None):
    """A random direction in the parameter pytree; zero outside the top-level key ``only``."""
    leaves, treedef = jax.tree.flatten(params)
    keys = jax.random.split(key, len(leaves))
    v = jax.tree.unflatten(treedef, [jax.random.normal(k, l.shape, l.dtype) for k, l in zip(keys, leaves)])
    if only is not None:
        v = {name: (sub if name == only else jax.tree.map(jnp.zeros_like, sub)) for name, sub in v.items()}
    return v


def _check_directional(fun, params, key, only=None):
    """grad(fun)(params) . v against the central difference of fun along a random v.

    One jitted probe per ``fun`` evaluates the gradient and both shifted values, so each
    test compiles once (the directions share their shapes).
    """
    v = _directions(params, key, only)
    analytic, plus, minus = map(float, _probe(fun)(params, v))
    numeric = (plus - minus) / (2 * FD_STEP)
    assert np.isfinite(analytic)
    assert abs(analytic - numeric) <= FD_ATOL + FD_RTOL * abs(numeric), (only, analytic, numeric)
    return analytic


_PROBES = {}


def _probe(fun):
    if fun not in _PROBES:

        @jax.jit
        def probe(params, v):
            grad = jax.grad(fun)(params)
            analytic = sum(jnp.vdot(g, d) for g, d in zip(jax.tree.leaves(grad), jax.tree.leaves(v)))
            shifted = lambda step: fun(jax.tree.map(lambda p, d: p + step * d, params, v))
            plus, minus = jax.vmap(shifted)(jnp.array([FD_STEP, -FD_STEP]))
            return analytic, plus, minus

        _PROBES[fun] = probe
    return _PROBES[fun]


def _policy(field=None, **config):
    field = sphere([0.0, 0.0, 0.0], 0.3) if field is None else field
    return make_policy(field, jnp.asarray(GOAL), config=PolicyConfig(**config))


@pytest.mark.parametrize("integrator", ["euler", "rk4"])
def test_grad_start_goal_k_beta(x64, integrator):
    policy = _policy()
    fun = lambda p: _run(
        policy.with_goal(p["goal"]).replace(k=p["k"], beta=p["beta"]), p["start"], integrator=integrator
    )
    params = {"goal": jnp.asarray(GOAL), "k": policy.k, "beta": policy.beta, "start": jnp.asarray(START)}
    # One direction per kind of parameter, so a wrong one cannot hide behind the others.
    for i, name in enumerate(params):
        derivative = _check_directional(fun, params, jax.random.PRNGKey(i), only=name)
        assert abs(derivative) > 1e-6, f"{name} does not influence the loss; the check would be empty"


def test_grad_field_parameters_sphere_and_network(x64):
    start = jnp.asarray(START)
    sphere_fun = lambda field: _run(_policy(field), start)
    _check_directional(sphere_fun, sphere([0.0, 0.05, 0.0], 0.3), jax.random.PRNGKey(1))
    params = TinyNet().init(jax.random.PRNGKey(0), jnp.zeros(3))["params"]
    params = jax.tree.map(lambda p: p.astype(jnp.float64), params)
    net_fun = lambda p: _run(_policy(NetField(p)), start)
    derivative = _check_directional(net_fun, params, jax.random.PRNGKey(2))
    assert abs(derivative) > 1e-8


def test_grad_learned_base_ds_parameters(x64):
    base = learned_base_ds(jnp.asarray(GOAL), jax.random.PRNGKey(0), hidden=(8,))
    # Non-zero read-out so every layer matters (a fresh correction is exactly zero).
    base = base.replace(
        params=jax.tree.map(lambda p: 0.3 * jax.random.normal(jax.random.PRNGKey(5), p.shape, p.dtype), base.params)
    )
    policy = make_policy(sphere([0.0, 0.0, 0.0], 0.3), jnp.asarray(GOAL), base=base)
    start = jnp.asarray(START)
    fun = lambda p: _run(policy.replace(base=policy.base.replace(params=p)), start)
    _check_directional(fun, policy.base.params, jax.random.PRNGKey(3))


def test_grad_under_vmap_and_remat_matches_single_starts(x64):
    policy = _policy()
    starts = jnp.array([START, (-1.0, -0.2, 0.1), (-0.8, 0.3, -0.25)])

    # remat_chunk=16 of 60 steps: checkpointed chunks and a remainder.
    batched = jax.jit(jax.vmap(jax.grad(lambda s: _run(policy, s, remat_chunk=16))))(starts)
    single = jax.jit(jax.grad(lambda s: _run(policy, s)))
    np.testing.assert_allclose(batched, np.stack([single(s) for s in starts]), atol=VMAP_ATOL)
