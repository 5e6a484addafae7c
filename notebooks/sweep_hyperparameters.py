# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Hyperparameter sweeps in one compile
#
# A sweep in `vger_jax` is `jit(vmap(train))`: every configuration that shares shapes is one
# lane of a single compiled program, not a Python loop of separate compiles. Settings that are
# arrays inside the computation — the seed, the noise scale $\sigma_{\max}$, the SIREN's first
# frequency $\omega_0$, learning rates, loss weights, the policy's $k$ and $\beta$ — can take
# any number of values at once; settings that change shapes (network width, batch sizes,
# steps) split the grid into groups, one compile each.
#
# This notebook
# 1. fits UDFs to the embedded default cloud for $\sigma_{\max} \times \omega_0 \times$ seeds
#    in **one** compile and maps the held-out field error;
# 2. sweeps the policy's $k \times \beta$ on the exact geometry of a synthetic scene and maps
#    success rate and clearance.
#
# Both data sets are **synthetic** (the default cloud is sampled from analytic primitives; the
# scene is analytic geometry): the numbers measure the method, not a real reconstruction.
# With `VGER_SMALL=1` everything runs with tiny settings (the tests execute the notebook that way).
# The same sweeps run from the command line: `vger sweep udf --grid sigma_max=0.05,0.1
# --grid omega0=15,25 --seeds 3 --out runs/sweep_udf`.

# %%
import os
import time

import vger_jax  # noqa: F401  (first: sets the CPU XLA flag before jax initialises)

# isort: split

import jax
import matplotlib.pyplot as plt
import numpy as np

from vger_jax.cloud import default_cloud_path, load_cloud
from vger_jax.sweep import HeldOut, RolloutSettings, policy_sweep, scene_problem, udf_sweep
from vger_jax.sweep import policy as policy_sweeps
from vger_jax.sweep import udf as udf_sweeps
from vger_jax.udf import UDFConfig
from vger_jax.viz.sweep_figures import plot_heatmap

SMALL = os.environ.get("VGER_SMALL") == "1"
T0 = time.perf_counter()
print("device:", jax.devices()[0], "| small settings" if SMALL else "| full settings")

# %% [markdown]
# ## 1. UDF fits: $\sigma_{\max} \times \omega_0 \times$ seeds
#
# The base recipe is the `quick` preset (the paper's network and loss, 1200 steps, a quarter of
# the queries uniform in the box); with small settings a 2×16 SIREN for 60 steps. Every
# configuration trains on the same point set for its seed, with the exact brute-force
# nearest-neighbour targets computed inside the jitted fit. Field error is the held-out
# mean $|f - d|$ near the surface (queries drawn like the training queries, with the base
# $\sigma$ range for every configuration so they are scored alike), in normalised units.

# %%
cloud = load_cloud(default_cloud_path())
if SMALL:
    base = UDFConfig.quick(
        n_points=600, surface_batch=300, width=16, hidden_layers=2, steps=60, learning_rates=(1e-3, 3e-4)
    )
    udf_grid = {"sigma_max": [0.02, 0.05, 0.1], "omega0": [10.0, 25.0, 40.0]}
    udf_seeds, held_out = 2, HeldOut.for_config(base, n_queries=2000)
else:
    base = UDFConfig.quick()
    udf_grid = {"sigma_max": [0.01, 0.02, 0.05, 0.1, 0.2], "omega0": [10.0, 15.0, 25.0, 40.0, 60.0]}
    udf_seeds, held_out = 3, HeldOut.for_config(base)

traces_before = udf_sweeps.TRACE_COUNT[0]
udf_result = udf_sweep(cloud, udf_grid, seeds=udf_seeds, base=base, held_out=held_out, progress=False)
group = udf_result.groups[0]
n_runs = len(udf_result.runs)
print(
    f"{n_runs} fits ({len(udf_grid['sigma_max'])} sigma_max x {len(udf_grid['omega0'])} omega0 x {udf_seeds} seeds), "
    f"{base.total_steps} steps each: compile {group.compile_s:.1f} s, train + evaluate {group.run_s:.1f} s"
)
assert len(udf_result.groups) == 1 and udf_sweeps.TRACE_COUNT[0] - traces_before == 1, "one compile for the whole grid"
assert udf_result.n_failed == 0

# %%
fig, axes = plt.subplots(1, 2, figsize=(10, 4), layout="constrained")
image = plot_heatmap(axes[0], udf_result, "field_mae", x="omega0", y="sigma_max")
fig.colorbar(image, ax=axes[0])
image = plot_heatmap(axes[1], udf_result, "field_mae_box", x="omega0", y="sigma_max")
fig.colorbar(image, ax=axes[1])
fig.suptitle(f"UDF held-out field error, mean over {udf_seeds} seeds (synthetic default cloud)")
plt.show()

best = udf_result.best()
print(
    f"best: sigma_max={best['sigma_max']}, omega0={best['omega0']}: near-surface |f - d| "
    f"{best['field_mae_mean']:.4f} ± {best['field_mae_std']:.4f} (std over seeds); "
    f"uniform-box |f - d| {best['field_mae_box_mean']:.4f}"
)

# %% [markdown]
# The spread over seeds (initialisation, batches, noise) tells how much of a difference between
# two cells is real. A cell whose spread is as large as its gap to the best is not worse.

# %%
spread = udf_result.mean_array("field_mae", ["sigma_max", "omega0"])
std = np.array(
    [
        [
            next(s for s in udf_result.summary() if s["sigma_max"] == a and s["omega0"] == b)["field_mae_std"]
            for b in udf_grid["omega0"]
        ]
        for a in udf_grid["sigma_max"]
    ]
)
for i, a in enumerate(udf_grid["sigma_max"]):
    cells = "  ".join(f"{spread[i, j]:.4f}±{std[i, j]:.4f}" for j in range(len(udf_grid["omega0"])))
    print(f"sigma_max={a:<5g} {cells}")

# %% [markdown]
# ## 2. The policy: $k \times \beta$ on a synthetic scene
#
# The metric policy $\dot x = [I - w(f)\,u u^\top]\, g_{\mathrm{base}}(x)$ with
# $w = f_{\mathrm{blow}}/(1 + f_{\mathrm{blow}})$, $f_{\mathrm{blow}} = k\, e^{-\beta f}/(f+\epsilon)^4$,
# on the exact signed distance of the `table` scene in its normalised frame (the region of
# interest scaled to $[-1, 1]$, where the paper's $k = 20$, $\beta = 100$ apply). Random starts
# in free space head for the scene's task goals; a run succeeds when it reaches its goal
# without its clearance falling below the robot radius. $k$ sets how hard the surface pushes
# back, $\beta$ how far from the surface that push reaches ($\sim 1/\beta$).

# %%
if SMALL:
    settings = RolloutSettings(steps=200, dt=0.02, integrator="euler", goal_tolerance=0.03, robot_radius=0.01)
    policy_grid = {"k": [2.0, 20.0, 200.0], "beta": [20.0, 100.0, 400.0]}
    n_starts, policy_seeds = 12, 1
else:
    settings = RolloutSettings(steps=1000, dt=0.01, integrator="rk4", goal_tolerance=0.02, robot_radius=0.01)
    policy_grid = {"k": [0.2, 2.0, 20.0, 200.0, 2000.0], "beta": [10.0, 30.0, 100.0, 300.0, 1000.0]}
    n_starts, policy_seeds = 64, 2

problem = scene_problem("table", n_starts=n_starts)
traces_before = policy_sweeps.TRACE_COUNT[0]
policy_result = policy_sweep(problem, policy_grid, seeds=policy_seeds, base_rollout=settings, progress=False)
group = policy_result.groups[0]
print(
    f"{len(policy_result.runs)} configurations x {n_starts} starts, {settings.steps} {settings.integrator} steps: "
    f"compile {group.compile_s:.1f} s, roll out {group.run_s:.2f} s"
)
assert len(policy_result.groups) == 1 and policy_sweeps.TRACE_COUNT[0] - traces_before == 1

# %%
fig, axes = plt.subplots(1, 3, figsize=(14, 4), layout="constrained")
for ax, metric, cmap in zip(
    axes, ["success_rate", "collision_rate", "min_clearance"], ["viridis", "magma_r", "viridis"]
):
    image = plot_heatmap(ax, policy_result, metric, x="beta", y="k", cmap=cmap)
    fig.colorbar(image, ax=ax)
fig.suptitle(f"metric policy on the synthetic 'table' scene ({n_starts} random starts x {policy_seeds} seed(s))")
plt.show()

best = policy_result.best()
print(
    f"best: k={best['k']:g}, beta={best['beta']:g}: success {best['success_rate_mean']:.2f}, "
    f"collisions {best['collision_rate_mean']:.2f}, min clearance {best['min_clearance_mean']:.3f} (normalised)"
)
paper = next(s for s in policy_result.summary() if s["k"] == 20.0 and s["beta"] == 100.0)
print(
    f"paper values k=20, beta=100: success {paper['success_rate_mean']:.2f}, collisions {paper['collision_rate_mean']:.2f}"
)

# %% [markdown]
# What to read in the maps: $\beta$ sets how far from the surfaces the metric acts (the blow-up
# decays like $e^{-\beta f}$; with $k = 20$, $\beta = 100$, $w \geq 0.9$ out to $f = 0.1$). With a small $\beta$ it acts far from
# every obstacle, so trajectories slow to a crawl in front of them and few reach their goal within
# the horizon; with a large $\beta$ it acts in a thin shell only, so more trajectories get
# through, passing closer (the minimum clearance drops), and with a weak $k$ they may touch the
# surface. $k$ matters most where $\beta$ is small. The minimum clearance is signed (exact
# geometry): negative means a trajectory entered the solid.
#
# From the command line the same grid is
# `vger sweep policy --scene table --grid k=2,20,200 --grid beta=20,100,400 --out runs/sweep_policy`,
# which also writes `sweep.csv`, `sweep.json` and `sweep.png`, and resumes if interrupted.

# %%
print(f"notebook wall time {time.perf_counter() - T0:.1f} s")
