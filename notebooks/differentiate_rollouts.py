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
# # Differentiating through rollouts
#
# The policy of VGER is a vector field $\dot x = [I - w(f)\,u u^\top]\, g_{\mathrm{base}}(x)$
# around a distance field $f$ (the fitted UDF), with $u = \nabla f / |\nabla f|$ and
# $w = f_{\mathrm{blow}} / (1 + f_{\mathrm{blow}})$, $f_{\mathrm{blow}} = k\, e^{-\beta f} / (f + \epsilon)^4$.
# `vger_jax.policy.rollout` integrates a batch of starts in one `lax.scan`, so any loss of the
# trajectories can be differentiated with `jax.grad` with respect to everything that enters:
# the gains $k$ and $\beta$, the goal, the starts, the parameters of a learned base DS and the
# parameters of the UDF.
#
# This notebook
# 1. builds a wall with a narrow slot (exact box distances) and fits a small UDF to points on it;
# 2. defines a loss on a batch of rollouts: distance to the goal, clearance, path length;
# 3. takes its gradient with respect to $k$, $\beta$, the goal, the starts, the base-DS and the UDF parameters;
# 4. checks every one of them against central finite differences in float64 (the notebook fails if they disagree);
# 5. shows that the default policy does not get through the slot, and uses gradient descent
#    (optax) on the gains alone, and on the gains plus a learned base DS, to get through;
# 6. does the same with geodesic guidance as the base DS (`make_guided_policy`), which goes
#    round the wall, and compares gradient descent with and without it.
#
# With `VGER_SMALL=1` everything runs with tiny settings (the tests execute the notebook that way).

# %%
import os
import time

import vger_jax  # noqa: F401  (first: sets the CPU XLA flag before jax initialises)

# isort: split

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
import optax

from vger_jax.cloud import PointCloud
from vger_jax.metrics.trajectory import success
from vger_jax.numerics import safe_normalize
from vger_jax.policy import (
    GuidanceConfig,
    PolicyConfig,
    box,
    distance_and_gradient,
    learned_base_ds,
    make_guided_policy,
    make_policy,
    modulation_weight,
    rollout,
    union,
)
from vger_jax.policy.losses import TERMS, RolloutLossConfig, rollout_loss
from vger_jax.udf import UDF, UDFConfig, fit_udf

SMALL = os.environ.get("VGER_SMALL") == "1"
T0 = time.perf_counter()

# The rollout problem (world units; the policy's speed is at most 1 unit / time).
STEPS, DT = 400, 0.01  # horizon T = 4 time units
N_TRAIN = 4 if SMALL else 8  # starts the loss is optimised on
N_HELD_OUT = 3 if SMALL else 7  # other starts, for the success rate only
GOAL_TOLERANCE = 0.05  # success: the trajectory ends this close to the goal ...
ROBOT_RADIUS = 0.01  # ... and never comes closer than this to the wall
LOSS = RolloutLossConfig(terminal=1.0, progress=1.0, clearance=10.0, path_length=0.05, margin=0.02)

# The fitted UDF (only its gradients are checked here; the optimisation runs on the exact field).
UDF_FIT = (
    dict(n_points=1500, surface_batch=750, hidden_layers=2, width=32, steps=200)
    if SMALL
    else dict(n_points=4000, surface_batch=1000, hidden_layers=3, width=64, steps=1500)
)

# Gradient check and optimisation.
FD_STEP = 1e-6  # central-difference step, float64
GRAD_RTOL = 1e-5  # |autodiff - finite difference| / |finite difference|, float64
GRAD_NONZERO = 1e-8  # every checked derivative must exceed this, or the check would be empty
GRID = 3 if SMALL else 7  # (k, beta) grid per axis for the loss landscape
ITERATIONS = 40 if SMALL else 300
LEARNING_RATE_GAINS = 0.05  # Adam, on log k and log beta
LEARNING_RATE_BASE = 3e-3  # Adam, on the base-DS network
print(f"SMALL={SMALL}: {N_TRAIN} training starts, {STEPS} steps of dt={DT}, {ITERATIONS} iterations")

# %% [markdown]
# ## 1. A wall with a narrow slot
#
# Two boxes form a wall of thickness $2a$ in the plane $x = 0$ with a slot of half-width $h$ around
# $y = 0$. Its exact distance is `union(box, box)` from `vger_jax.policy` (signed: negative inside).
# The goal is behind the slot, the starts are spread in front of the wall. The slot is as wide as
# the range over which the default metric ($k = 20$, $\beta = 100$) acts, which is what makes it
# hard: the cell prints the modulation weight $w$ of the defaults at the slot's half-width.

# %%
HALF_THICKNESS, SLOT_HALF_WIDTH, WALL_HALF_HEIGHT, WALL_HALF_DEPTH = 0.05, 0.04, 0.6, 0.3
_yc = 0.5 * (SLOT_HALF_WIDTH + WALL_HALF_HEIGHT)
_hy = 0.5 * (WALL_HALF_HEIGHT - SLOT_HALF_WIDTH)
BOX_SPECS = [((0.0, s * _yc, 0.0), (HALF_THICKNESS, _hy, WALL_HALF_DEPTH)) for s in (1.0, -1.0)]


def wall():
    """The exact field, built in the current default float type (float64 under enable_x64)."""
    return union([box(c, h) for c, h in BOX_SPECS])


FIELD = wall()
GOAL = jnp.array([0.5, 0.0, 0.0])
TRAIN_STARTS = jnp.stack([jnp.full(N_TRAIN, -0.5), jnp.linspace(-0.3, 0.3, N_TRAIN), jnp.zeros(N_TRAIN)], -1)
HELD_OUT_STARTS = jnp.stack(
    [
        jnp.full(N_HELD_OUT, -0.45),
        jnp.linspace(-0.27, 0.27, N_HELD_OUT) + 0.013,
        0.06 * (-1.0) ** jnp.arange(N_HELD_OUT),
    ],
    -1,
)


def draw_wall(ax):
    for (cx, cy, _), (hx, hy, _) in BOX_SPECS:
        ax.add_patch(plt.Rectangle((cx - hx, cy - hy), 2 * hx, 2 * hy, color="0.6"))
    ax.plot(*GOAL[:2], "k*", ms=14)
    ax.set(xlim=(-0.6, 0.6), ylim=(-0.45, 0.45), aspect="equal", xlabel="x", ylabel="y")


_d = PolicyConfig()
print(
    f"default metric at f = h = {SLOT_HALF_WIDTH}: w = {float(modulation_weight(SLOT_HALF_WIDTH, _d.k, _d.beta, _d.eps)):.6f}; "
    f"at f = 2h: w = {float(modulation_weight(2 * SLOT_HALF_WIDTH, _d.k, _d.beta, _d.eps)):.4f}"
)

fig, ax = plt.subplots(figsize=(5, 4))
draw_wall(ax)
ax.plot(TRAIN_STARTS[:, 0], TRAIN_STARTS[:, 1], "bo", label="training starts")
ax.plot(HELD_OUT_STARTS[:, 0], HELD_OUT_STARTS[:, 1], "c^", label="held-out starts (z = ±0.06)")
ax.legend(loc="lower left", fontsize=8)
ax.set_title("wall with a slot, z = 0 section")
plt.show()

# %% [markdown]
# ### A small UDF of the same wall
#
# The pipeline's policy runs on a SIREN UDF fitted to a point cloud. To differentiate with respect
# to real network parameters, we sample points uniformly on the boxes' faces (area-weighted) and fit a
# small UDF with `fit_udf` (the quick preset, fewer points, steps and units). Its error against the
# exact distance is printed; a small fit closes part of the slot, which does not matter for the
# gradient check.


# %%
def sample_box_surface(center, half, n, rng):
    """n points uniform on the surface of the box (center (3,), half extents (3,))."""
    center, half = np.asarray(center, np.float64), np.asarray(half, np.float64)
    areas = np.tile([half[1] * half[2], half[0] * half[2], half[0] * half[1]], 2)
    face = rng.choice(6, size=n, p=areas / areas.sum())  # faces +x, +y, +z, -x, -y, -z
    u = rng.uniform(-1.0, 1.0, size=(n, 3))
    u[np.arange(n), face % 3] = np.where(face < 3, 1.0, -1.0)
    return center + u * half


rng = np.random.default_rng(0)
cloud_points = np.concatenate([sample_box_surface(c, h, UDF_FIT["n_points"] // 2, rng) for c, h in BOX_SPECS])
assert np.abs(np.asarray(FIELD.signed(jnp.asarray(cloud_points, jnp.float32)))).max() < 1e-6  # on the surface
udf_config = UDFConfig.quick_siren(
    **UDF_FIT, steps_per_chunk=100
)  # the SIREN alone: its weights are what is differentiated
fit = fit_udf(PointCloud(cloud_points.astype(np.float32)), udf_config)
UDF_FIELD = fit.udf

xs, ys = np.meshgrid(np.linspace(-0.6, 0.6, 121), np.linspace(-0.45, 0.45, 91))
plane = np.stack([xs, ys, np.zeros_like(xs)], -1).astype(np.float32)
exact = np.abs(np.asarray(FIELD.signed(jnp.asarray(plane))))
learned = np.asarray(UDF_FIELD(jnp.asarray(plane)))
near = exact < 0.1
print(
    f"UDF: {udf_config.hidden_layers}x{udf_config.width} SIREN, {udf_config.total_steps} steps, "
    f"fit {fit.report['timings']['train_s']:.1f} s"
)
print(
    f"|UDF - exact| on the z=0 section: mean {np.abs(learned - exact).mean():.4f}, "
    f"within 0.1 of the wall {np.abs(learned - exact)[near].mean():.4f}; "
    f"at the slot centre: UDF {float(UDF_FIELD(jnp.zeros(3))):.4f}, exact {SLOT_HALF_WIDTH}"
)

fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
for ax, values, title in zip(axes, (exact, learned), ("exact distance", "fitted UDF")):
    im = ax.contourf(xs, ys, values, levels=np.linspace(0, 0.4, 21), cmap="viridis", extend="max")
    ax.contour(xs, ys, values, levels=[0.02, 0.04], colors="w", linewidths=0.6)
    ax.set(aspect="equal", title=title, xlabel="x", ylabel="y")
fig.colorbar(im, ax=axes, shrink=0.8)
plt.show()

# %% [markdown]
# ## 2. A loss on a batch of rollouts
#
# For each start, `vger_jax.policy.losses.rollout_loss` rolls the policy out for $T$ Euler steps
# and combines, with $d_t = |x_t - g|$ and $f$ the (signed) distance to the wall,
#
# $$\ell = w_T\, d_T + w_P\, \tfrac{1}{T+1}\textstyle\sum_t d_t
#   + w_C\, \tfrac{1}{T+1}\sum_t \mathrm{relu}(m - f(x_t))^2/m^2 + w_L \sum_t |x_{t+1} - x_t|,$$
#
# averaged over the batch: where the trajectory ends, how fast it gets there (this term still has a
# slope when a trajectory is stuck and $d_T$ is flat), a smooth hinge that is zero while the
# trajectory keeps a margin $m$ from the wall, and the path length. `goal_tolerance=0` keeps the
# hold-still mask of `rollout` from switching, so the loss has no jump at the goal ball.
#
# The parameters are collected in one pytree; `policy_from` builds the `MetricPolicy` from them.

# %%
BASE0 = learned_base_ds(GOAL, jax.random.PRNGKey(0), hidden=(32, 32), length_scale=0.5)


def policy_from(p, field):
    """p: {"k", "beta", "goal" (3,), "base": MLP params}; field: any distance-field pytree."""
    policy = make_policy(field, p["goal"], base=BASE0.replace(params=p["base"]))
    return policy.replace(k=p["k"], beta=p["beta"])


def batch_loss(p, field):
    """The loss of the rollouts of policy_from(p, field) from the starts p["start"] (B, 3)."""
    return rollout_loss(policy_from(p, field), p["start"], steps=STEPS, dt=DT, config=LOSS)


defaults = PolicyConfig()
PARAMS0 = {
    "k": jnp.asarray(defaults.k),
    "beta": jnp.asarray(defaults.beta),
    "goal": GOAL,
    "start": TRAIN_STARTS,
    "base": BASE0.params,
}
loss0, (terms0, result0) = jax.jit(batch_loss)(PARAMS0, UDF_FIELD)
print(
    f"loss at the defaults, on the UDF: {float(loss0):.4f}; batch means of the terms: "
    + ", ".join(f"{n} {float(jnp.mean(terms0[n])):.4f}" for n in TERMS)
)
print(f"smallest UDF value along these trajectories: {float(jnp.min(result0.min_distance)):.4f}")

# %% [markdown]
# ## 3. Gradients
#
# `jax.grad` of that scalar with respect to the whole pytree, with the UDF as one more leaf: $k$ and
# $\beta$ (scalars), the goal (3,), the starts (B, 3), the base-DS network and the SIREN weights.
# A fresh base DS has a zero read-out layer (its network output is exactly zero), so its gradient
# lives in the read-out alone (printed per layer); that is the layer gradient descent moves first.


# %%
def loss_all(q, udf=UDF_FIELD):
    """The loss as a function of one pytree: PARAMS0's entries and "udf", the SIREN weights."""
    return batch_loss({n: v for n, v in q.items() if n != "udf"}, udf.replace(params=q["udf"]))[0]


grads = jax.jit(jax.grad(loss_all))({**PARAMS0, "udf": UDF_FIELD.params})
tree_norm = lambda t: float(jnp.sqrt(sum(jnp.sum(x * x) for x in jax.tree.leaves(t))))
print(f"dL/dk    = {float(grads['k']):+.4e}")
print(f"dL/dbeta = {float(grads['beta']):+.4e}")
print(f"dL/dgoal = {np.array2string(np.asarray(grads['goal']), precision=4)}")
print(f"|dL/dstart| per start = {np.array2string(np.linalg.norm(np.asarray(grads['start']), axis=-1), precision=4)}")
print(
    f"|dL/d base-DS params| = {tree_norm(grads['base']):.4e} ({sum(x.size for x in jax.tree.leaves(BASE0.params))} parameters); "
    f"per layer {[round(tree_norm(layer), 6) for layer in grads['base']]}"
)
print(
    f"|dL/d UDF params|     = {tree_norm(grads['udf']):.4e} ({sum(x.size for x in jax.tree.leaves(UDF_FIELD.params))} parameters)"
)

# %% [markdown]
# ## 4. Check against finite differences (float64)
#
# For each kind of parameter $\theta$ we take one direction $v$ (the unit vector for $k$ and $\beta$,
# a random unit vector in the goal, the starts, the base-DS network and the UDF network) and compare
# the directional derivative $\nabla_\theta L \cdot v$ from `jax.grad` with the central difference
# $(L(\theta + \varepsilon v) - L(\theta - \varepsilon v)) / 2\varepsilon$, everything in float64
# (`jax.enable_x64`). One jitted probe computes the gradient and all shifted losses (vmapped over
# the directions), so it compiles once. The field is the fitted UDF: a SIREN is smooth wherever it
# is positive (its $|\cdot|$ read-out has a kink only on its zero set, which the trajectories stay
# away from: the minimum along them is printed in section 2), so the loss is differentiable in the
# classical sense and the central difference converges to the derivative (section 4b shows why
# the exact box field is not used for this check).


# %%
def probe_directions(fun, params, key, names):
    """A jitted probe(params, directions, eps) -> (autodiff, central difference), one entry per
    name in ``names``: the directional derivative of the scalar ``fun`` along a random unit
    direction in params[name] (the unit vector for a scalar), zero in the other entries."""
    directions = []
    for name, k in zip(names, jax.random.split(key, len(names))):
        leaves, treedef = jax.tree.flatten(params[name])
        keys = jax.random.split(k, len(leaves))
        d = [
            jnp.ones_like(x) if x.ndim == 0 else jax.random.normal(kk, x.shape, x.dtype) for kk, x in zip(keys, leaves)
        ]
        norm = jnp.sqrt(sum(jnp.sum(x * x) for x in d))
        zero = {n: jax.tree.map(jnp.zeros_like, params[n]) for n in params}
        directions.append({**zero, name: jax.tree.unflatten(treedef, [x / norm for x in d])})
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *directions)

    @jax.jit
    def probe(params, stacked, eps):
        g = jax.grad(fun)(params)
        dot = lambda v: sum(jnp.vdot(a, b) for a, b in zip(jax.tree.leaves(g), jax.tree.leaves(v)))
        shifted = lambda v, s: fun(jax.tree.map(lambda a, b: a + s * b, params, v))
        plus = jax.vmap(lambda v: shifted(v, eps))(stacked)
        minus = jax.vmap(lambda v: shifted(v, -eps))(stacked)
        return jax.vmap(dot)(stacked), (plus - minus) / (2 * eps)

    return probe, stacked


NAMES = ("k", "beta", "goal", "start", "base", "udf")
with jax.enable_x64(True):
    to64 = lambda t: jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), t)
    udf64 = UDF(
        params=to64(UDF_FIELD.params),
        center=to64(UDF_FIELD.center),
        scale=to64(UDF_FIELD.scale),
        config=UDF_FIELD.config,
    )
    params64 = {**to64(PARAMS0), "udf": udf64.params}
    probe, stacked = probe_directions(lambda q: loss_all(q, udf64), params64, jax.random.PRNGKey(1), NAMES)
    analytic, numeric = (np.asarray(a, np.float64) for a in probe(params64, stacked, FD_STEP))
    dtypes = {str(x.dtype) for x in jax.tree.leaves(params64)}

rel_err = np.abs(analytic - numeric) / np.abs(numeric)
print(f"float64 check (dtypes {sorted(dtypes)}), central difference step {FD_STEP:g}, tolerance {GRAD_RTOL:g}")
print(f"{'parameter':>10} {'size':>6} {'autodiff':>14} {'finite diff.':>14} {'rel. error':>10}")
for name, a, n, e in zip(NAMES, analytic, numeric, rel_err):
    size = sum(x.size for x in jax.tree.leaves(params64[name]))
    print(f"{name:>10} {size:>6} {a:>14.7e} {n:>14.7e} {e:>10.1e}")
assert dtypes == {"float64"}, dtypes
assert np.all(np.abs(numeric) > GRAD_NONZERO), "a parameter does not influence the loss: the check would be empty"
assert np.all(rel_err < GRAD_RTOL), f"gradients disagree with finite differences: {dict(zip(NAMES, rel_err))}"

# %% [markdown]
# ### 4b. Why not the exact field for this check
#
# The exact distance of a union is the minimum over its parts, and in the slot the two boxes are
# equally far on the mid-plane $y = 0$: $\nabla f$, hence $u$ and the velocity, flip across it. A
# trajectory in the slot crosses that crease many times, and each Euler step that lands on the
# other side jumps a little. The loss is then a piecewise-smooth function with many tiny jumps:
# `jax.grad` is the derivative of the smooth pieces (what the optimiser below uses), while a central
# difference that straddles a jump is off by (jump) / $2\varepsilon$; whether it straddles one
# depends on $\varepsilon$ and the direction, so the agreement is erratic. Below: how often the
# trajectories cross the crease, and the central difference along one random start direction for
# several $\varepsilon$, next to the autodiff value (printed, not asserted).

# %%
with jax.enable_x64(True):
    field64 = wall()
    exact64 = to64(PARAMS0)
    fun_exact = lambda q: batch_loss(q, field64)[0]
    probe_exact, stacked_exact = probe_directions(fun_exact, exact64, jax.random.PRNGKey(2), ("start",))
    spread = [
        (eps, *(float(x[0]) for x in probe_exact(exact64, stacked_exact, eps))) for eps in (1e-4, 1e-5, 1e-6, 1e-7)
    ]
    traj = rollout(policy_from(exact64, field64), exact64["start"], steps=STEPS, dt=DT, goal_tolerance=0.0).trajectories
    nearer = jnp.sign(field64.parts[0].signed(traj) - field64.parts[1].signed(traj))
    crossings = np.asarray(jnp.sum(nearer[:, 1:] != nearer[:, :-1], -1))
print(f"crease crossings per trajectory (exact field, defaults): {crossings.tolist()}")
for eps, a, n in spread:
    print(f"  eps {eps:.0e}: autodiff {a:+.6e}, central difference {n:+.6e}, rel. difference {abs(a - n) / abs(n):.1e}")

# %% [markdown]
# ## 5. The defaults do not get through
#
# From here on the policy runs on the exact field. A start succeeds when its trajectory ends within
# `GOAL_TOLERANCE` of the goal and its signed clearance never drops below `ROBOT_RADIUS`
# (`vger_jax.metrics.trajectory.success`).


# %%
@jax.jit
def evaluate(p, starts):
    """(success (B,) bool, trajectories (B, T+1, 3)) of policy_from(p, FIELD) from starts."""
    traj = rollout(policy_from(p, FIELD), starts, steps=STEPS, dt=DT, goal_tolerance=0.0).trajectories
    return success(traj, p["goal"], FIELD, tolerance=GOAL_TOLERANCE, robot_radius=ROBOT_RADIUS), traj


ALL_STARTS = jnp.concatenate([TRAIN_STARTS, HELD_OUT_STARTS])  # one batch: one compile per policy


def split(values):
    values = np.asarray(values)
    return {"train": values[:N_TRAIN], "held-out": values[N_TRAIN:]}


default_policy = make_policy(FIELD, GOAL)  # PolicyConfig() defaults and the plain goal attractor
default_all = rollout(default_policy, ALL_STARTS, steps=STEPS, dt=DT, goal_tolerance=0.0).trajectories
default_traj = split(default_all)
default_ok = success(default_all, GOAL, FIELD, tolerance=GOAL_TOLERANCE, robot_radius=ROBOT_RADIUS)
default_success = split(default_ok)
print(
    f"default policy: success {default_success['train'].sum()}/{N_TRAIN} training starts, "
    f"{default_success['held-out'].sum()}/{N_HELD_OUT} held-out"
)

# The optimisation starts from a fresh learned base DS: the attractor up to its projection's
# softplus ramp, a relative change of the velocity of the order printed here.
fresh_ok, _ = evaluate(PARAMS0, ALL_STARTS)
along = default_all.reshape(-1, 3)
v_fresh = policy_from(PARAMS0, FIELD).base(along)
v_attr = default_policy.base(along)
print(
    f"fresh learned base DS: success {int(fresh_ok.sum())}/{len(ALL_STARTS)} (default {int(default_ok.sum())}"
    f"/{len(ALL_STARTS)}); max |g_fresh - g_attractor| / |g_attractor| along the default trajectories "
    f"{float(jnp.max(jnp.linalg.norm(v_fresh - v_attr, axis=-1) / jnp.linalg.norm(v_attr, axis=-1))):.1e}"
)

# Where do the default trajectories stop, and why?
final = jnp.asarray(default_traj["train"][:, -1])
f_end, df_end = distance_and_gradient(FIELD, final)
u_end, _ = safe_normalize(df_end)
g_end, _ = safe_normalize(default_policy.base(final))
w_end = modulation_weight(f_end, default_policy.k, default_policy.beta, default_policy.eps)
speed_end = jnp.linalg.norm(default_policy(final), axis=-1)
print(f"{'start y':>8} {'end x':>7} {'end y':>7} {'f(end)':>7} {'w(end)':>9} {'|u.g/|g||':>9} {'speed':>8}")
alignment = jnp.abs(jnp.sum(u_end * g_end, -1))
for s, x, f, w, c, v in zip(TRAIN_STARTS[:, 1], final, f_end, w_end, alignment, speed_end):
    print(
        f"{float(s):>8.3f} {float(x[0]):>7.3f} {float(x[1]):>7.3f} {float(f):>7.4f} {float(w):>9.6f} {float(c):>9.4f} {float(v):>8.1e}"
    )
TRAP_W, TRAP_COS = 0.99, 0.99  # "blocked": w above this and |cos(u, base velocity)| above this
trapped = (final[:, 0] > HALF_THICKNESS) & (w_end > TRAP_W) & (alignment > TRAP_COS)
print(
    f"{int(trapped.sum())}/{N_TRAIN} default trajectories end past the exit (x > {HALF_THICKNESS}) with "
    f"w > {TRAP_W} and the base velocity within {np.degrees(np.arccos(TRAP_COS)):.1f} degrees of ±u"
)

# %% [markdown]
# The mechanism behind the table: the metric removes the velocity along $\pm u$, *away from* the
# wall as much as towards it. Just past the exit, on the line from an exit corner to the goal, the
# attractor points straight away from that corner, i.e. along $u$, and $w \approx 1$ while $f$ is
# about the slot's half-width: nearly all of the velocity is removed and the trajectory stops
# (the `speed` column). The count above says how many default trajectories end in that trap.
#
# Larger $\beta$ or smaller $k$ shrink the range of the metric. How the loss and the success rate
# depend on the gains is computed next on a grid of $(k, \beta)$, plotted in section 7 (the
# default is the white cross there).

# %%
ks = jnp.geomspace(1.0, 50.0, GRID)
betas = jnp.geomspace(50.0, 800.0, GRID)
grid_k, grid_beta = (a.ravel() for a in jnp.meshgrid(ks, betas, indexing="ij"))


@jax.jit
def gains_sweep(k, beta):
    p = {**PARAMS0, "k": k, "beta": beta}
    loss, (_, result) = batch_loss(p, FIELD)
    ok = success(result.trajectories, GOAL, FIELD, tolerance=GOAL_TOLERANCE, robot_radius=ROBOT_RADIUS)
    return loss, jnp.mean(ok)


grid_loss, grid_success = (np.asarray(a).reshape(GRID, GRID) for a in jax.vmap(gains_sweep)(grid_k, grid_beta))
best = np.unravel_index(np.argmax(grid_success), grid_success.shape)
print(
    f"best success on the grid: {grid_success[best]:.2f} at k = {float(ks[best[0]]):.3g}, beta = {float(betas[best[1]]):.3g}"
)

# %% [markdown]
# ## 6. Gradient descent on the gains, and on the gains plus a learned base DS
#
# Both runs minimise the same loss on the training starts with Adam, $k$ and $\beta$ through their
# logarithms (so they stay positive). *Gains*: only $\log k$ and $\log\beta$ move. *Gains + base DS*:
# the network of the `LearnedBaseDS` moves too. That base DS keeps its convergence guarantee
# whatever the network learns (it always has a component towards the goal), so the optimiser can
# bend the approach but not stop it. The base-DS gradient is masked to zero in the first run, so
# both share one compiled step.

# %%
OPTIMIZER = optax.chain(
    optax.clip_by_global_norm(1.0),  # a rollout gradient can spike when a trajectory flips sides
    optax.multi_transform(
        {"gains": optax.adam(LEARNING_RATE_GAINS), "base": optax.adam(LEARNING_RATE_BASE)},
        {"log_k": "gains", "log_beta": "gains", "base": "base"},
    ),
)


def full_params(t):
    return {**PARAMS0, "k": jnp.exp(t["log_k"]), "beta": jnp.exp(t["log_beta"]), "base": t["base"]}


@jax.jit
def train_step(t, opt_state, base_on):
    (loss, (_, result)), g = jax.value_and_grad(lambda t: batch_loss(full_params(t), FIELD), has_aux=True)(t)
    g = {**g, "base": jax.tree.map(lambda x: base_on * x, g["base"])}
    updates, opt_state = OPTIMIZER.update(g, opt_state, t)
    ok = success(result.trajectories, GOAL, FIELD, tolerance=GOAL_TOLERANCE, robot_radius=ROBOT_RADIUS)
    return optax.apply_updates(t, updates), opt_state, loss, jnp.mean(ok)


def optimise(train_base: bool):
    t = {"log_k": jnp.log(PARAMS0["k"]), "log_beta": jnp.log(PARAMS0["beta"]), "base": BASE0.params}
    opt_state = OPTIMIZER.init(t)
    history = []
    for _ in range(ITERATIONS):
        t_next, opt_state, loss, rate = train_step(t, opt_state, jnp.asarray(float(train_base)))
        history.append((float(loss), float(rate), float(jnp.exp(t["log_k"])), float(jnp.exp(t["log_beta"]))))
        t = t_next
    return full_params(t), np.array(history)  # history row i: the loss and success of iterate i


runs = {}
for name, train_base in (("gains", False), ("gains + base DS", True)):
    t0 = time.perf_counter()
    runs[name] = optimise(train_base)
    p, hist = runs[name]
    print(
        f"{name:>16}: {time.perf_counter() - t0:5.1f} s, loss {hist[0, 0]:.4f} -> {hist[-1, 0]:.4f}, "
        f"k = {float(p['k']):.3g}, beta = {float(p['beta']):.3g}"
    )

# %% [markdown]
# ## 7. Results
#
# Success rates of the default policy and of the two optimised ones, on the training starts and on
# held-out starts (other positions, off the $z = 0$ plane). The verdict printed at the end is
# computed from these numbers.

# %%
results = {"default": default_success}
trajs = {"default": default_traj}
clearances = {"default": float(jnp.min(FIELD.signed(default_all)))}
for name, (p, _) in runs.items():
    ok, tr = evaluate(p, ALL_STARTS)
    results[name], trajs[name], clearances[name] = split(ok), split(tr), float(jnp.min(FIELD.signed(tr)))

print(f"{'policy':>16} {'train':>9} {'held-out':>9} {'min clearance':>14}")
for name, r in results.items():
    print(f"{name:>16} {r['train'].mean():>9.2f} {r['held-out'].mean():>9.2f} {clearances[name]:>14.4f}")

rate = {name: r["train"].mean() for name, r in results.items()}
both = {name: np.concatenate([r["train"], r["held-out"]]).mean() for name, r in results.items()}
assert rate["gains + base DS"] > rate["default"], "gradient descent did not improve on the defaults"
if rate["gains"] >= rate["gains + base DS"]:
    verdict = (
        f"the gains alone do as well as gains + base DS ({rate['gains']:.0%} of the training starts; "
        f"default {rate['default']:.0%})"
    )
elif rate["gains"] > rate["default"]:
    verdict = (
        f"the gains alone get {rate['gains']:.0%} of the training starts through (default {rate['default']:.0%}); "
        f"only with the learned base DS do {rate['gains + base DS']:.0%} get through"
    )
else:
    verdict = (
        f"the gains alone cannot do it ({rate['gains']:.0%}, default {rate['default']:.0%}); "
        f"the learned base DS gets {rate['gains + base DS']:.0%} through"
    )
print("verdict:", verdict)
print(
    f"all starts (training + held-out): default {both['default']:.0%}, gains {both['gains']:.0%}, "
    f"gains + base DS {both['gains + base DS']:.0%}"
)
for name in results:
    tr = np.concatenate([np.asarray(trajs[name]["train"]), np.asarray(trajs[name]["held-out"])])
    failed = ~np.concatenate([results[name]["train"], results[name]["held-out"]])
    if failed.any():
        end = tr[failed, -1]
        passed = end[:, 0] > HALF_THICKNESS
        print(
            f"{name}: {failed.sum()} failures; {passed.sum()} of them passed the wall, ending "
            f"{np.array2string(np.linalg.norm(end - np.asarray(GOAL), axis=-1), precision=3)} from the goal"
        )

# %%
fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
for ax, name in zip(axes, results):
    draw_wall(ax)
    for split, style in (("train", "-"), ("held-out", "--")):
        for tr, ok in zip(np.asarray(trajs[name][split]), results[name][split]):
            ax.plot(tr[:, 0], tr[:, 1], style, color="tab:green" if ok else "tab:red", lw=1.2)
            ax.plot(tr[0, 0], tr[0, 1], "o", color="k", ms=3)
    ax.set_title(
        f"{name}: {results[name]['train'].sum()}/{N_TRAIN} train, "
        f"{results[name]['held-out'].sum()}/{N_HELD_OUT} held-out"
    )
fig.suptitle("trajectories (z = 0 projection); green: success, red: failure; dashed: held-out starts")
plt.show()

fig, axes = plt.subplots(1, 3, figsize=(15, 3.8))
for name, (_, hist) in runs.items():
    axes[0].plot(hist[:, 0], label=name)
    axes[1].plot(hist[:, 1], label=name)
axes[0].set(xlabel="iteration", ylabel="loss", title="loss on the training starts", yscale="log")
axes[1].set(xlabel="iteration", ylabel="success rate", title="success on the training starts", ylim=(-0.05, 1.05))
axes[0].legend()
im = axes[2].pcolormesh(
    np.log10(np.asarray(ks)), np.log10(np.asarray(betas)), grid_loss.T, shading="nearest", cmap="magma"
)
for i in range(GRID):
    for j in range(GRID):
        axes[2].text(
            np.log10(float(ks[i])),
            np.log10(float(betas[j])),
            f"{grid_success[i, j]:.2f}",
            ha="center",
            va="center",
            fontsize=7,
            color="c",
        )
for name, (_, hist) in runs.items():
    axes[2].plot(np.log10(hist[:, 2]), np.log10(hist[:, 3]), lw=1.5, label=name)
axes[2].plot(np.log10(defaults.k), np.log10(defaults.beta), "wx", ms=10)
axes[2].set(xlabel="log10 k", ylabel="log10 beta", title="loss over (k, beta) (numbers: success)")
axes[2].legend(fontsize=7)
fig.colorbar(im, ax=axes[2])
plt.show()
# %% [markdown]
# ## 8. With geodesic guidance
#
# `make_guided_policy` puts the same metric over a different base DS: the descent direction of the
# geodesic distance to the goal, computed by fast marching on a grid of the field where free space
# is $f > r$, with $r$ the distance at which the default metric's weight is one half, plus a margin
# (`vger_jax.policy.guidance`). The slot ($h = 0.04$) is narrower than $2r$, so the map goes round
# the wall instead of through it. The map is a constant of the rollout: gradients with respect to
# $k$, $\beta$, the goal (`with_goal_fixed_map`), the starts and the attractor's gains flow exactly
# as before. Gradient descent on the gains then runs through the guided policy, with the same loss
# and optimiser settings as the "gains" run above.

# %%
GUIDE_BOX = ((-0.7, -0.9, -0.7), (0.7, 0.9, 0.7))
t0 = time.perf_counter()
GUIDED0 = make_guided_policy(
    FIELD, GOAL, lower=GUIDE_BOX[0], upper=GUIDE_BOX[1], guidance=GuidanceConfig(resolution=32 if SMALL else 48)
)
print(
    f"guidance built in {time.perf_counter() - t0:.2f} s: r = {float(GUIDED0.base.clearance):.3f}, "
    f"grid {GUIDED0.base.distance.shape}"
)


def guided_from(p):
    policy = GUIDED0.replace(base=GUIDED0.base.with_goal_fixed_map(p["goal"]))
    return policy.replace(k=p["k"], beta=p["beta"])


def guided_loss(p):
    return rollout_loss(guided_from(p), p["start"], steps=STEPS, dt=DT, config=LOSS)


GAINS_ADAM = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(LEARNING_RATE_GAINS))


@jax.jit
def guided_step(t, opt_state):
    gains = lambda t: {**PARAMS0, "k": jnp.exp(t["log_k"]), "beta": jnp.exp(t["log_beta"])}
    (loss, (_, result)), g = jax.value_and_grad(lambda t: guided_loss(gains(t)), has_aux=True)(t)
    updates, opt_state = GAINS_ADAM.update(g, opt_state, t)
    ok = success(result.trajectories, GOAL, FIELD, tolerance=GOAL_TOLERANCE, robot_radius=ROBOT_RADIUS)
    return optax.apply_updates(t, updates), opt_state, loss, jnp.mean(ok)


t = {"log_k": jnp.log(PARAMS0["k"]), "log_beta": jnp.log(PARAMS0["beta"])}
opt_state = GAINS_ADAM.init(t)
guided_hist = []
t0 = time.perf_counter()
GUIDED_ITERATIONS = 8 if SMALL else 100  # the guided defaults already reach: fewer steps show the trend
for _ in range(GUIDED_ITERATIONS):
    t_next, opt_state, loss, rate_i = guided_step(t, opt_state)
    guided_hist.append((float(loss), float(rate_i)))
    t = t_next
guided_hist = np.array(guided_hist)
guided_opt = {**PARAMS0, "k": jnp.exp(t["log_k"]), "beta": jnp.exp(t["log_beta"])}
print(
    f"guided gains: {time.perf_counter() - t0:5.1f} s, loss {guided_hist[0, 0]:.4f} -> {guided_hist[-1, 0]:.4f}, "
    f"k = {float(guided_opt['k']):.3g}, beta = {float(guided_opt['beta']):.3g}"
)

compare = {}
for name, p in (
    ("paper, default", PARAMS0),
    ("paper, gains", runs["gains"][0]),
    ("paper, gains + base DS", runs["gains + base DS"][0]),
):
    tr = rollout(policy_from(p, FIELD), ALL_STARTS, steps=STEPS, dt=DT, goal_tolerance=0.0).trajectories
    compare[name] = (tr, float(batch_loss({**p, "start": TRAIN_STARTS}, FIELD)[0]))
for name, p in (("guided, default", PARAMS0), ("guided, gains", guided_opt)):
    tr = rollout(guided_from(p), ALL_STARTS, steps=STEPS, dt=DT, goal_tolerance=0.0).trajectories
    compare[name] = (tr, float(guided_loss({**p, "start": TRAIN_STARTS})[0]))
print(f"{'policy':>24} {'train':>6} {'held-out':>8} {'loss':>8} {'min clearance':>14} {'mean path':>10}")
guided_rates = {}
for name, (tr, loss) in compare.items():
    ok_all = np.asarray(success(tr, GOAL, FIELD, tolerance=GOAL_TOLERANCE, robot_radius=ROBOT_RADIUS))
    ok = {"train": ok_all[:N_TRAIN], "held-out": ok_all[N_TRAIN:]}  # (``split`` was reused by a plot loop)
    guided_rates[name] = ok_all.mean()
    length = float(jnp.mean(jnp.sum(jnp.linalg.norm(jnp.diff(tr, axis=1), axis=-1), -1)))
    print(
        f"{name:>24} {ok['train'].mean():>6.2f} {ok['held-out'].mean():>8.2f} {loss:>8.4f} "
        f"{float(jnp.min(FIELD.signed(tr))):>14.4f} {length:>10.3f}"
    )
assert guided_rates["guided, default"] > guided_rates["paper, default"], "guidance did not help the defaults"

fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
for ax, name in zip(axes, ("guided, default", "guided, gains")):
    tr = np.asarray(compare[name][0])
    for row in tr:
        ax.plot(row[:, 0], row[:, 2], "-", color="tab:green", lw=1.0)
    for (cx, _, cz), (hx, _, hz) in BOX_SPECS[:1]:
        ax.add_patch(plt.Rectangle((cx - hx, cz - hz), 2 * hx, 2 * hz, color="0.6"))
    ax.plot(GOAL[0], GOAL[2], "k*", ms=14)
    ax.set(aspect="equal", xlabel="x", ylabel="z", title=f"{name} (x-z projection: over and under the wall)")
plt.show()
print(f"notebook ran in {time.perf_counter() - T0:.0f} s")
