"""The PyTorch reference (benchmarks/reference_torch) computes what vger_jax computes.

Skipped where torch is not installed (CI). Tolerances, float32 both sides:
* FORWARD_ATOL 2e-5: f of the same SIREN weights (ω0 = 25 amplifies rounding per layer);
* LOSS_RTOL 1e-4: the four loss terms on the same batch;
* GRAD_RTOL 2e-3 (relative to the largest entry of each tensor): parameter gradients;
* ROLLOUT_ATOL 1e-5: states of a 60-step rollout, step by step;
* TARGET_ATOL 3e-7: exact nearest distances (float32, coordinates in [-1, 1]) against float64
  brute force and across implementations: the rounding of one float32 direct difference,
  square, sum and root, a few ulp of distances below ~2.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from benchmarks.reference_torch import policy as tpolicy  # noqa: E402
from benchmarks.reference_torch import udf as tudf  # noqa: E402
from vger_jax.policy import make_policy, rollout, sphere  # noqa: E402
from vger_jax.udf import UDFConfig, init_udf  # noqa: E402
from vger_jax.udf.siren import siren_for  # noqa: E402
from vger_jax.udf.siren_grad import nearest_distance_fused, nearest_distance_mm  # noqa: E402
from vger_jax.udf.targets import KDTreeTargets, brute_targets  # noqa: E402
from vger_jax.udf.train import udf_loss  # noqa: E402

FORWARD_ATOL = 2e-5
LOSS_RTOL = 1e-4
GRAD_RTOL = 2e-3
ROLLOUT_ATOL = 1e-5
TARGET_ATOL = 3e-7


def _small(width=32, output="abs"):
    config = UDFConfig(width=width, output=output)
    udf = init_udf(jax.random.key(3), config)
    model = tudf.Siren(config.hidden_layers, config.width, config.omega0, config.output).load_flax(udf.params)
    return config, udf, model


def _batch(n=64, seed=0):
    rng = np.random.default_rng(seed)
    points = rng.uniform(-0.8, 0.8, (200, 3)).astype(np.float32)
    surface = points[rng.choice(200, n, replace=False)]
    queries = (surface + 0.05 * rng.standard_normal(surface.shape)).astype(np.float32)
    return points, surface, queries


@pytest.mark.parametrize("output", ["abs", "linear"])
def test_siren_forward_matches(output):
    _, udf, model = _small(output=output)
    x = np.random.default_rng(1).uniform(-1, 1, (100, 3)).astype(np.float32)
    ours = np.asarray(udf.normalized(jnp.asarray(x)))
    theirs = model(torch.as_tensor(x)).detach().numpy()
    np.testing.assert_allclose(theirs, ours, atol=FORWARD_ATOL)
    # and back: the torch parameters read into flax give the same network
    back = model.to_flax()
    for name in back:
        for leaf in ("kernel", "bias"):
            np.testing.assert_array_equal(back[name][leaf], np.asarray(udf.params[name][leaf]))


def test_reference_init_follows_the_bounds():
    model = tudf.Siren(3, 256, 25.0, generator=torch.Generator().manual_seed(0))
    w0 = model.sines[0].weight.detach().numpy()
    w1 = model.sines[1].weight.detach().numpy()
    assert np.abs(w0).max() <= 1 / 3 and np.abs(w0).max() > 0.9 / 3
    assert np.abs(w1).max() <= np.sqrt(6 / 256) / 25 and np.abs(w1).max() > 0.9 * np.sqrt(6 / 256) / 25
    assert np.abs(model.sines[1].bias.detach().numpy()).max() > 0.5 / 16  # biases drawn, not zero


def test_targets_match_kdtree():
    points, _, queries = _batch()
    ours = KDTreeTargets(points)(queries)
    theirs = tudf.nearest_distance(torch.as_tensor(queries), torch.as_tensor(points), block=17).numpy()
    np.testing.assert_allclose(theirs, ours, rtol=1e-5, atol=1e-7)


def _hard_target_case(seed=0):
    """Points with near-duplicates (pairs 1e-4 apart, where the expansion's ranking errs) and
    queries on points, 1e-5 off them, at the recipe's noise scales and far away."""
    rng = np.random.default_rng(seed)
    base = rng.uniform(-1, 1, (300, 3))
    points = np.concatenate([base, base[:100] + 1e-4 * rng.standard_normal((100, 3))]).astype(np.float32)
    on = points[rng.choice(len(points), 100)]
    queries = np.concatenate(
        [
            on,
            on + 1e-5 * rng.standard_normal(on.shape),
            on + 0.0025 * rng.standard_normal(on.shape),
            on + 0.1 * rng.standard_normal(on.shape),
            rng.uniform(-1.5, 1.5, (100, 3)),
        ]
    ).astype(np.float32)
    d64 = np.sqrt(((queries[:, None, :].astype(np.float64) - points[None].astype(np.float64)) ** 2).sum(-1))
    return points, queries, d64


def test_fast_targets_are_exact_against_float64():
    points, queries, d64 = _hard_target_case()
    q, p = torch.as_tensor(queries), torch.as_tensor(points)
    fast = tudf.nearest_distance_fast(q, p, block=97)  # the default, 4 candidates
    # the value is the float32 distance to the float64 nearest point (or to one as near)
    np.testing.assert_allclose(fast.numpy(), d64.min(1), rtol=0, atol=TARGET_ATOL)
    direct = tudf.nearest_distance(q, p, block=97)
    np.testing.assert_allclose(fast.numpy(), direct.numpy(), rtol=0, atol=TARGET_ATOL)
    # one candidate (a plain argmin of the expansion) picks the wrong one of a near-duplicate
    # pair here, 2.6e-4 off on this case: the reason for recomputing several candidates
    one = tudf.nearest_distance_fast(q, p, block=97, candidates=1).numpy()
    assert np.abs(one - d64.min(1)).max() > 100 * TARGET_ATOL


def test_expansion_alone_would_not_be_exact():
    """Why the candidates' distances are recomputed: the |q|² − 2q·p + |p|² value itself is off
    by far more than TARGET_ATOL at small distances (this test fails if that ever stops being so,
    and then the recomputation would be unnecessary)."""
    points, queries, d64 = _hard_target_case()
    q, p = torch.as_tensor(queries), torch.as_tensor(points)
    mm = torch.cdist(q, p, compute_mode="use_mm_for_euclid_dist").min(1).values.numpy()
    assert np.abs(mm - d64.min(1)).max() > 10 * TARGET_ATOL


def test_fast_targets_match_vger_jax():
    points, queries, d64 = _hard_target_case(1)
    theirs = tudf.nearest_distance_fast(torch.as_tensor(queries), torch.as_tensor(points)).numpy()
    q, p = jnp.asarray(queries), jnp.asarray(points)
    for name, ours in (
        ("brute_targets", brute_targets(q, p)),
        ("nearest_distance_fused", jax.jit(nearest_distance_fused)(q, p)),
        ("nearest_distance_mm", jax.jit(nearest_distance_mm)(q, p)),
    ):
        np.testing.assert_allclose(np.asarray(ours), theirs, rtol=0, atol=TARGET_ATOL, err_msg=name)
        np.testing.assert_allclose(np.asarray(ours), d64.min(1), rtol=0, atol=TARGET_ATOL, err_msg=name)


@pytest.mark.parametrize("mode", ["autograd", "func"])
def test_loss_and_gradients_match(mode):
    config, udf, model = _small()
    points, surface, queries = _batch()
    targets = KDTreeTargets(points)(queries)
    (loss, ours), grads = jax.value_and_grad(udf_loss, has_aux=True)(
        udf.params, siren_for(config), config, jnp.asarray(surface), jnp.asarray(queries), jnp.asarray(targets)
    )
    s, q, t = (torch.as_tensor(a) for a in (surface, queries, targets))
    if mode == "autograd":
        terms = tudf.loss_terms(model, s, q, t, config.alpha_surf, config.alpha_eik)
        terms[0].backward()
        tgrads = {n: p.grad.numpy() for n, p in model.named_parameters()}
        theirs = terms.detach().numpy()
    else:
        from torch.func import grad

        params = {n: p.detach() for n, p in model.named_parameters()}
        g, theirs = grad(tudf.functional_loss(model, config.alpha_surf, config.alpha_eik), has_aux=True)(
            params, s, q, t
        )
        tgrads = {n: v.numpy() for n, v in g.items()}
        theirs = theirs.numpy()
    np.testing.assert_allclose(theirs, np.asarray(ours), rtol=LOSS_RTOL)
    for i in range(config.hidden_layers):
        ref = np.asarray(grads[f"sine_{i}"]["kernel"]).T
        np.testing.assert_allclose(tgrads[f"sines.{i}.weight"], ref, atol=GRAD_RTOL * np.abs(ref).max())
    ref = np.asarray(grads["readout"]["bias"])
    np.testing.assert_allclose(tgrads["readout.bias"], ref, atol=GRAD_RTOL * np.abs(ref).max())


def test_train_step_modes_run_and_agree_on_cpu():
    points, _, _ = _batch()
    pts = torch.as_tensor(points)
    out = {m: tudf.train(pts, mode=m, steps=6, surface_batch=50, width=16, warmup_steps=2) for m in ("eager", "func")}
    out["eager cdist_direct"] = tudf.train(
        pts, mode="eager", steps=6, surface_batch=50, width=16, warmup_steps=2, targets="cdist_direct"
    )
    for m, r in out.items():
        assert r["steps_run"] == 6 and np.all(np.isfinite(r["history"])), m
        assert r["steps_per_s"] > 0
    assert out["eager"]["targets"] == "fast" and out["eager cdist_direct"]["targets"] == "cdist_direct"
    # same seed, same batches, same maths: the two gradient routes give the same run, and so
    # do the two exact target computations
    np.testing.assert_allclose(out["func"]["history"], out["eager"]["history"], rtol=1e-4)
    np.testing.assert_allclose(out["eager cdist_direct"]["history"], out["eager"]["history"], rtol=1e-4)
    with pytest.raises(ValueError, match="targets"):
        tudf.train(pts, steps=1, surface_batch=50, width=16, targets="kdtree")


def test_lr_schedule_matches():
    config = UDFConfig()
    from vger_jax.udf.config import lr_at

    for step in (0, 3999, 4000, 7999, 8000, 12000, 15999):
        assert tudf.lr_at(step, config.total_steps) == lr_at(config, step)


def test_sampler_distribution():
    points = torch.as_tensor(_batch()[0])
    sampler = tudf.Sampler(points, surface_batch=100, seed=0)
    s0, q0 = sampler(0)
    s1, _ = sampler(1)
    assert len(set(map(tuple, torch.cat([s0, s1]).numpy().tolist()))) == 200  # one epoch = a permutation
    sigma = (q0 - s0).norm(dim=1).numpy() / np.sqrt(3)
    assert sigma.max() < 0.1 * 5 and sigma.min() > 0.0


@pytest.mark.parametrize("grad_mode", ["autograd", "func"])
def test_rollout_matches_step_by_step_on_a_sphere(grad_mode):
    centre, radius = np.array([0.0, 0.0, 0.0]), 0.3
    goal = np.array([0.8, 0.1, -0.05], np.float32)
    starts = np.array([[-0.8, 0.0, 0.0], [-0.7, 0.3, 0.1], [-0.6, -0.4, 0.2]], np.float32)
    policy = make_policy(sphere(jnp.asarray(centre, jnp.float32), jnp.float32(radius)), jnp.asarray(goal))
    ours = np.asarray(rollout(policy, jnp.asarray(starts), steps=60, dt=0.02, goal_tolerance=0.0).trajectories)

    def field(x):
        return ((x - torch.as_tensor(centre, dtype=x.dtype)).norm(dim=-1) - radius).abs()

    g = torch.as_tensor(goal)
    step = tpolicy.make_step(field, g, dt=0.02, grad_mode=grad_mode)
    theirs = tpolicy.rollout(step, torch.as_tensor(starts), 60, g)["trajectories"].numpy()
    np.testing.assert_allclose(theirs, ours, atol=ROLLOUT_ATOL)
    assert np.abs(ours[:, -1] - ours[:, 0]).max() > 0.3  # it moved: the comparison is not trivial


def test_rollout_matches_on_a_siren():
    config, udf, model = _small(width=32)
    goal = np.array([0.5, 0.5, 0.5], np.float32)
    starts = np.random.default_rng(2).uniform(-1, 1, (16, 3)).astype(np.float32)
    policy = make_policy(udf, jnp.asarray(goal))
    ours = np.asarray(rollout(policy, jnp.asarray(starts), steps=30, dt=0.01, goal_tolerance=0.0).trajectories)
    step = tpolicy.make_step(lambda x: model(x), torch.as_tensor(goal), dt=0.01)
    theirs = tpolicy.rollout(step, torch.as_tensor(starts), 30, torch.as_tensor(goal))["trajectories"].numpy()
    np.testing.assert_allclose(theirs, ours, atol=ROLLOUT_ATOL)
