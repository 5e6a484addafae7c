"""The jitted eikonal solver (vger_jax.policy.eikonal) against analytic distances and against
scikit-fmm in float64 on the same grids; blocked and enclosed cells; anisotropic spacing;
float32 vs float64; and the guidance built by either solver."""

import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from _cup import CUP_GOAL, CUP_STARTS, HI, LO, cup_field
from vger_jax.policy import fields as F
from vger_jax.policy.eikonal import eikonal_distance, masked_distance
from vger_jax.policy.guidance import (
    GoalUnreachableError,
    GuidanceConfig,
    geodesic_guidance,
    guidance_grid,
    make_guided_policy,
    resolve_solver,
)

skfmm = pytest.importorskip("skfmm")

# Against the analytic distance to a sphere of radius R0 (free space), in grid spacings h:
# first-order fast marching errs by O(h log(1/h)) along the diagonals (2.1 h measured at 64^3,
# scikit-fmm alike), second order by well under one cell (0.57 h at 64^3).
FIRST_ORDER_TOL_H = 2.5
SECOND_ORDER_TOL_H = 0.75
# Against scikit-fmm, float64, same phi and mask: order 1 solves the same discrete equations
# (differences are rounding); order 2 differs where scikit-fmm keeps the other direction's
# second neighbour (ridges behind obstacles) and where its quadratic has no root: a max and a
# 99th percentile, in h.
SAME_EQUATIONS_TOL_H = 1e-9
ORDER2_VS_FMM_MAX_H = 0.25
ORDER2_VS_FMM_P99_H = 0.02
# With anisotropic spacing some interface cells hold more than a neighbour's solution, and
# scikit-fmm's quadratic still counts them (frozen), where the upwind (Godunov) update drops
# them: order 1 then differs by up to 6e-3 h (measured, 24^3, dx = 1, 0.5, 0.75).
ANISO_ORDER1_VS_FMM_H = 0.01
ANISO_ORDER2_VS_FMM_H = 0.4  # order 2, the same case: 0.30 h measured (both 0.48 h from the analytic distance)
ACCURACY_CLASS_RATIO = 1.1  # the solver's max and mean error vs the analytic distance, over scikit-fmm's
# float32 vs float64 solve of the same problem (distances up to ~40 h): 2e-5 h typically; in a
# few cells the second-order stencil's choices (d_2 <= d_1, d_1 - d_2 <= dx) flip on rounding
# (4.6e-3 h measured): a max and a 99th percentile.
F32_VS_F64_MAX_H = 1e-2
F32_VS_F64_P99_H = 1e-4
# D of the guidance map (blocked cells filled by the EDT included), jax vs fmm solver, in grid
# spacings; the solve alone differs by up to 0.25 h on this cup grid (40^3, 99 % below 1e-4 h).
GUIDANCE_MAP_TOL = 0.5

R0 = 1.0  # the source ball's radius in h (guidance.py seeds a ball of one spacing)


def _ball_phi(shape, goal, dx):
    axes = [np.arange(n) * d for n, d in zip(shape, dx)]
    x = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    return np.linalg.norm(x - np.asarray(goal), axis=-1) - R0 * max(dx)  # as guidance.py: one largest spacing


N = 24  # one grid shape for the solver tests: each (shape, dtype, order) compiles once


def _wall_problem():
    """A goal behind a wall open at its top and its two sides: D goes round it."""
    goal = (18.3, 11.2, 12.7)
    phi = _ball_phi((N, N, N), goal, (1.0, 1.0, 1.0))
    blocked = np.zeros((N, N, N), bool)
    blocked[10:13, 1:23, 0:19] = True
    return phi, blocked


@pytest.mark.parametrize("order, tol", [(1, FIRST_ORDER_TOL_H), (2, SECOND_ORDER_TOL_H)])
def test_free_space_is_the_euclidean_distance(x64, order, tol):
    phi = _ball_phi((N, N, N), (9.4, 13.1, 11.8), (1.0, 1.0, 1.0))
    d, reached, info = eikonal_distance(phi, dx=1.0, order=order)
    d = np.asarray(d)
    assert info["converged"] and np.asarray(reached).all()
    outside = phi > 0
    err = np.abs(d - phi)[outside]  # phi is the exact signed distance to the sphere
    assert err.max() <= tol, err.max()
    inside = phi < 0
    assert np.all(d[inside] < 0) and np.all(d[outside] > 0)  # signed like phi
    if order == 2:  # the second order is the more accurate (and by a clear margin on average)
        d1 = np.asarray(eikonal_distance(phi, dx=1.0, order=1)[0])
        assert err.mean() < 0.5 * np.abs(d1 - phi)[outside].mean()


@pytest.mark.parametrize("order", [1, 2])
def test_around_a_wall_matches_scikit_fmm(x64, order):
    phi, blocked = _wall_problem()
    ref = skfmm.distance(np.ma.MaskedArray(phi, mask=blocked), dx=1.0, order=order)
    d, info = masked_distance(np.ma.MaskedArray(phi, mask=blocked), 1.0, order=order)
    assert info["converged"] and info["dtype"] == "float64"
    np.testing.assert_array_equal(np.ma.getmaskarray(d), np.ma.getmaskarray(ref))
    diff = np.abs(np.ma.getdata(d) - np.ma.getdata(ref))[~np.ma.getmaskarray(ref)]
    if order == 1:
        assert diff.max() <= SAME_EQUATIONS_TOL_H, diff.max()
    else:
        assert diff.max() <= ORDER2_VS_FMM_MAX_H and np.quantile(diff, 0.99) <= ORDER2_VS_FMM_P99_H, (
            diff.max(),
            np.quantile(diff, 0.99),
        )
    # The geodesic goes round the wall: right behind it D is far above the straight line.
    behind = (5, 11, 12)
    assert d[behind] > phi[behind] + 3.0, (d[behind], phi[behind])


def test_blocked_cells_and_an_enclosure_stay_unreachable(x64):
    n = N
    phi = _ball_phi((n, n, n), (9.5, 9.2, 10.1), (1.0, 1.0, 1.0))
    blocked = np.zeros((n, n, n), bool)
    shell = np.zeros((n, n, n), bool)
    shell[4:16, 4:16, 4:16] = True
    shell[5:15, 5:15, 5:15] = False  # a hollow cube around the source
    blocked |= shell
    d, reached, info = eikonal_distance(phi, blocked, 1.0)
    d, reached = np.asarray(d), np.asarray(reached)
    inner = np.zeros_like(shell)
    inner[5:15, 5:15, 5:15] = True
    assert reached[inner].all() and not reached[~inner].any()
    assert np.isinf(d[~inner]).all()  # blocked and cut off: +inf, never a number
    ref = skfmm.distance(np.ma.MaskedArray(phi, mask=blocked), dx=1.0)
    np.testing.assert_array_equal(~reached, np.ma.getmaskarray(ref))
    with pytest.raises(ValueError, match="no zero level set"):
        eikonal_distance(np.ones((N, N, N)), dx=1.0)


def test_anisotropic_spacing(x64):
    dx = (1.0, 0.5, 0.75)
    shape = (N, N, N)
    phi = _ball_phi(shape, (7.3, 8.1, 9.9), dx)
    outside = phi > 0
    for order, tol, vs_fmm in (
        (1, FIRST_ORDER_TOL_H, ANISO_ORDER1_VS_FMM_H),
        (2, SECOND_ORDER_TOL_H, ANISO_ORDER2_VS_FMM_H),
    ):
        d, info = masked_distance(np.ma.MaskedArray(phi, mask=np.zeros(shape, bool)), dx, order=order)
        d = np.ma.getdata(d)
        ref = skfmm.distance(phi, dx=dx, order=order)
        assert np.abs(d - ref).max() <= vs_fmm * max(dx), (order, np.abs(d - ref).max())
        # Against the analytic distance (physical units, in the largest spacing): as accurate as scikit-fmm.
        err, err_fmm = np.abs(d - phi)[outside], np.abs(ref - phi)[outside]
        assert err.max() <= tol * max(dx), (order, err.max())
        assert err.max() <= ACCURACY_CLASS_RATIO * err_fmm.max() and err.mean() <= ACCURACY_CLASS_RATIO * err_fmm.mean()


def test_float32_agrees_with_float64(x64):
    phi, blocked = _wall_problem()
    d64 = np.asarray(eikonal_distance(phi, blocked, 1.0, dtype=jnp.float64)[0])
    d32, _, info = eikonal_distance(phi.astype(np.float32), blocked, 1.0)
    assert info["dtype"] == "float32" and info["converged"]
    d32 = np.asarray(d32)
    np.testing.assert_array_equal(np.isinf(d32), np.isinf(d64))
    ok = np.isfinite(d64)
    diff = np.abs(d32[ok] - d64[ok])
    assert diff.max() <= F32_VS_F64_MAX_H and np.quantile(diff, 0.99) <= F32_VS_F64_P99_H, (
        diff.max(),
        np.quantile(diff, 0.99),
    )


@pytest.fixture(scope="module")
def cup_grid():
    return guidance_grid(cup_field(), LO, HI, resolution=40)


@pytest.mark.parametrize("solver", ["fmm", "jax"])
def test_guidance_reaches_around_the_cup_with_either_solver(cup_grid, solver):
    from vger_jax.policy import rollout

    config = GuidanceConfig(resolution=40, solver=solver)
    assert config.to_dict()["solver_used"] == solver
    policy = make_guided_policy(cup_field(), CUP_GOAL, grid=cup_grid, guidance=config)
    result = rollout(policy, CUP_STARTS, steps=1200, dt=0.01, goal_tolerance=0.02)
    assert np.all(np.asarray(result.reached))
    assert float(np.asarray(cup_field().signed(result.trajectories)).min()) > 0.05
    # The two solvers' maps: the same cells answered, D within a fraction of a cell.
    other = geodesic_guidance(cup_grid, CUP_GOAL, config=GuidanceConfig(solver="fmm" if solver == "jax" else "jax"))
    np.testing.assert_array_equal(np.asarray(policy.base.answer), np.asarray(other.answer))
    h = float(cup_grid.spacing.max())
    diff = np.abs(np.asarray(policy.base.distance) - np.asarray(other.distance))
    assert diff.max() <= GUIDANCE_MAP_TOL * h, diff.max() / h


@pytest.mark.parametrize("solver", ["fmm", "jax"])
def test_enclosed_goal_is_the_clear_error_with_either_solver(solver):
    plates = []
    for axis in range(3):
        for sign in (-1, 1):
            c = np.zeros(3)
            c[axis] = sign * 0.4
            e = np.full(3, 0.45)
            e[axis] = 0.05
            plates.append(F.box(c, e))
    shell = F.union(plates)
    config = GuidanceConfig(resolution=40, solver=solver)
    with pytest.raises(GoalUnreachableError, match="no start can reach"):
        make_guided_policy(shell, (0.0, 0.0, 0.0), lower=LO, upper=HI, guidance=config, starts=[[1.0, 1.0, 1.0]])


def test_solver_resolution(monkeypatch, cup_grid):
    assert jax.default_backend() == "cpu"
    assert resolve_solver("auto") == "fmm"  # scikit-fmm imports here (importorskip above), CPU backend
    assert GuidanceConfig().to_dict()["solver_used"] == "fmm"
    monkeypatch.setitem(sys.modules, "skfmm", None)  # import skfmm now raises ImportError
    assert resolve_solver("auto") == "jax"
    assert resolve_solver("jax") == "jax"
    with pytest.raises(ImportError, match="scikit-fmm"):
        geodesic_guidance(cup_grid, CUP_GOAL, config=GuidanceConfig(solver="fmm"))
    auto = geodesic_guidance(cup_grid, CUP_GOAL, config=GuidanceConfig(solver="auto"))  # the jax solver, no skfmm
    assert np.isfinite(np.asarray(auto.distance)).all()
    with pytest.raises(ValueError, match="solver"):
        GuidanceConfig(solver="dijkstra")  # pyright: ignore[reportArgumentType]
