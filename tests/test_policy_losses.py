"""Rollout losses: each term against a NumPy float64 recomputation from the trajectories and
the analytic sphere distance; the weighted batch mean; the signed clearance; config
validation; and jax.grad of the loss against central finite differences in float64."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vger_jax.policy import make_policy, rollout, sphere
from vger_jax.policy.losses import TERMS, RolloutLossConfig, combine_terms, rollout_loss, rollout_loss_terms

TERM_RTOL = 1e-10  # float64 terms vs their NumPy recomputation
FD_STEP = 1e-6  # central-difference step (float64)
FD_RTOL = 1e-6  # directional derivative vs its central difference, relative
CENTER, RADIUS = np.array([0.0, 0.0, 0.0]), 0.3
GOAL = np.array([1.0, 0.0, 0.0])
# Two starts pass close above the sphere (inside a 0.12 margin), one far from it.
STARTS = np.array([[-1.0, 0.12, 0.0], [-1.0, -0.1, 0.05], [-1.0, 1.5, 0.0]])


def _problem(steps=80, dt=0.03):
    policy = make_policy(sphere(CENTER, RADIUS), jnp.asarray(GOAL))
    return policy, rollout(policy, jnp.asarray(STARTS), steps=steps, dt=dt, goal_tolerance=0.0)


def test_terms_match_numpy_recomputation(x64):
    policy, result = _problem()
    margin = 0.12
    terms = rollout_loss_terms(result, policy.goal, policy.field, margin=margin)
    traj = np.asarray(result.trajectories, np.float64)
    d = np.linalg.norm(traj - GOAL, axis=-1)
    f = np.linalg.norm(traj - CENTER, axis=-1) - RADIUS
    hinge = np.maximum(margin - f, 0.0) / margin
    expected = {
        "terminal": d[:, -1],
        "progress": d.mean(-1),
        "clearance": (hinge**2).mean(-1),
        "path_length": np.linalg.norm(np.diff(traj, axis=1), axis=-1).sum(-1),
    }
    for name in TERMS:
        np.testing.assert_allclose(terms[name], expected[name], rtol=TERM_RTOL, err_msg=name)
    # The check is not empty: the near starts enter the margin, the far one never does.
    assert np.all(expected["clearance"][:2] > 0) and expected["clearance"][2] == 0.0


def test_loss_is_weighted_batch_mean(x64):
    policy, _ = _problem()
    config = RolloutLossConfig(terminal=2.0, progress=0.5, clearance=3.0, path_length=0.25, margin=0.12)
    loss, (terms, result) = rollout_loss(policy, jnp.asarray(STARTS), steps=80, dt=0.03, config=config)
    expected = np.mean(sum(getattr(config, n) * np.asarray(terms[n]) for n in TERMS))
    np.testing.assert_allclose(loss, expected, rtol=TERM_RTOL)
    np.testing.assert_allclose(combine_terms(terms, config), expected, rtol=TERM_RTOL)
    assert result.trajectories.shape == (3, 81, 3)


def test_clearance_uses_signed_distance_inside_a_solid(x64):
    # A trajectory straight through the sphere: at the centre |signed| = 0.3 is outside the
    # margin (no penalty), the signed distance -0.3 is deep inside it.
    _, result = _problem(steps=4)
    traj = jnp.asarray(np.linspace([-0.6, 0.0, 0.0], [0.6, 0.0, 0.0], 5)[None])
    result = result.replace(trajectories=traj, path_length=jnp.asarray([1.2]))
    field = sphere(CENTER, RADIUS)
    margin = 0.1
    signed = np.linalg.norm(np.asarray(traj[0]), axis=-1) - RADIUS
    hinge = np.maximum(margin - signed, 0.0) / margin
    terms = rollout_loss_terms(result, jnp.asarray(GOAL), field, margin=margin)
    np.testing.assert_allclose(terms["clearance"], [np.mean(hinge**2)], rtol=TERM_RTOL)
    unsigned_only = rollout_loss_terms(result, jnp.asarray(GOAL), lambda x: field(x), margin=margin)
    assert float(terms["clearance"][0]) > float(unsigned_only["clearance"][0])


def test_grad_matches_finite_differences(x64):
    policy, _ = _problem()
    config = RolloutLossConfig(margin=0.12)

    def fun(p):
        pol = policy.with_goal(p["goal"]).replace(k=p["k"], beta=p["beta"])
        return rollout_loss(pol, p["start"], steps=60, dt=0.03, config=config)[0]

    params = {"start": jnp.asarray(STARTS), "goal": jnp.asarray(GOAL), "k": policy.k, "beta": policy.beta}
    grad = jax.jit(jax.grad(fun))(params)
    shifted = jax.jit(lambda s, v: fun(jax.tree.map(lambda p, d: p + s * d, params, v)))  # one compile
    for i, name in enumerate(params):
        key = jax.random.PRNGKey(i)
        v = {
            n: (jax.random.normal(key, p.shape, p.dtype) if n == name else jnp.zeros_like(p)) for n, p in params.items()
        }
        analytic = float(jnp.vdot(grad[name], v[name]))
        numeric = (float(shifted(FD_STEP, v)) - float(shifted(-FD_STEP, v))) / (2 * FD_STEP)
        assert abs(numeric) > 1e-6, f"{name} does not influence the loss; the check would be empty"
        assert abs(analytic - numeric) <= FD_RTOL * abs(numeric), (name, analytic, numeric)


@pytest.mark.parametrize("field, value", [("terminal", -1.0), ("clearance", float("nan")), ("margin", 0.0)])
def test_invalid_config_is_rejected(field, value):
    with pytest.raises(ValueError, match=field):
        RolloutLossConfig(**{field: value})
