"""Base dynamical systems g_base(x): the motion the policy would make with no obstacles.

Two kinds, both pytrees callable as ``ds(x)`` with x (..., 3) in world units returning a
velocity (..., 3) in world units per unit time, so they are pure functions of (params, x)
and ``jax.grad`` reaches their parameters:

* ``GoalAttractor``: x' = -K (x - g) with a smooth speed saturation,
  v_max tanh(|v| / v_max) v / |v|, so the speed never exceeds v_max far from the goal and
  equals the linear attractor's near it.
* ``LearnedBaseDS``: the attractor plus a small MLP correction fitted to demonstrations
  (``fit_base_ds``). The correction is gated by 1 - exp(-|x - g|^2 / l^2), so it vanishes
  at the goal, and the sum is then projected so that the velocity always has a component
  towards the goal of at least ``rho`` times the attractor's speed. That projection makes
  |x - g| strictly decrease along every trajectory, whatever the network learned: the
  learned system converges to the goal by construction, not by luck of the fit.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from vger_jax.numerics import safe_norm, safe_normalize


def _tanh_ratio(z: jax.Array) -> jax.Array:
    """tanh(z) / z for z >= 0, exactly 1 at 0, with a finite gradient everywhere."""
    small = z < 1e-3
    z_safe = jnp.where(small, 1.0, z)
    # Below 1e-3 the series 1 - z^2/3 is exact to float64 rounding; it avoids 0/0.
    return jnp.where(small, 1.0 - z * z / 3.0, jnp.tanh(z_safe) / z_safe)


def saturate_speed(v: jax.Array, max_speed: jax.Array) -> jax.Array:
    """v (..., 3) rescaled to speed max_speed * tanh(|v| / max_speed): smooth, bounded by
    max_speed, identity to first order for |v| << max_speed, finite gradient at v = 0."""
    speed = safe_norm(v)
    return v * _tanh_ratio(speed / max_speed)[..., None]


@struct.dataclass
class GoalAttractor:
    """x' = saturate(-gain (x - goal)).

    goal: (3,) world units; gain: () 1/time (the exponential rate near the goal);
    max_speed: () world units/time (upper bound of the speed, reached far from the goal).
    """

    goal: jax.Array
    gain: jax.Array
    max_speed: jax.Array

    def __call__(self, x: jax.Array) -> jax.Array:
        return saturate_speed(-self.gain * (x - self.goal), self.max_speed)

    def speed_at_distance(self, r: jax.Array) -> jax.Array:
        """The attractor's speed at distance r (...) from the goal: v_max tanh(K r / v_max)."""
        return self.max_speed * jnp.tanh(self.gain * r / self.max_speed)

    def with_goal(self, goal: jax.Array) -> GoalAttractor:
        return self.replace(goal=jnp.asarray(goal))  # pyright: ignore[reportAttributeAccessIssue]  (flax.struct.dataclass adds replace at runtime)


def goal_attractor(goal, gain: float = 1.0, max_speed: float = 1.0) -> GoalAttractor:
    """Builds a ``GoalAttractor``; see the class for units."""
    goal = jnp.asarray(goal)
    if goal.shape != (3,):
        raise ValueError(f"goal must have shape (3,), got {goal.shape}")
    if not gain > 0 or not max_speed > 0:
        raise ValueError(f"gain and max_speed must be > 0, got gain={gain}, max_speed={max_speed}")
    dtype = goal.dtype if jnp.issubdtype(goal.dtype, jnp.floating) else jnp.result_type(float)
    return GoalAttractor(goal.astype(dtype), jnp.asarray(gain, dtype), jnp.asarray(max_speed, dtype))


# ----------------------------------------------------------------------------------------
# The correction network: a plain tanh MLP as a list of (W, b), so it is a pytree of arrays
# that follows the caller's dtype and needs no module object in the policy's treedef.


def init_mlp(key: jax.Array, sizes: Sequence[int], dtype=None) -> list[tuple[jax.Array, jax.Array]]:
    """Glorot-uniform weights, zero biases; the last layer is all zeros, so a fresh
    correction is exactly 0 and a fresh ``LearnedBaseDS`` equals its attractor."""
    dtype = dtype or jnp.result_type(float)
    params = []
    keys = jax.random.split(key, len(sizes) - 1)
    for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:])):
        last = i == len(sizes) - 2
        limit = np.sqrt(6.0 / (n_in + n_out))
        w = (
            jnp.zeros((n_in, n_out), dtype)
            if last
            else jax.random.uniform(keys[i], (n_in, n_out), dtype, -limit, limit)
        )
        params.append((w, jnp.zeros((n_out,), dtype)))
    return params


def apply_mlp(params: Sequence[tuple[jax.Array, jax.Array]], x: jax.Array) -> jax.Array:
    """x (..., n_in) -> (..., n_out); tanh between layers, linear output."""
    h = x
    for i, (w, b) in enumerate(params):
        h = h @ w + b
        if i < len(params) - 1:
            h = jnp.tanh(h)
    return h


@struct.dataclass
class LearnedBaseDS:
    """x' = P(attractor(x) + gate(x) * mlp(params, (x - goal) / length_scale)).

    attractor: the ``GoalAttractor`` (holds the goal); params: MLP weights, input 3,
    output 3 (world units/time); length_scale: () world units, the gate's radius and the
    input scaling; min_approach: () in (0, 1), rho in the projection P, which guarantees
    (x - g)/|x - g| . x' <= -rho * attractor speed, so |x - g| decreases monotonically.
    """

    attractor: GoalAttractor
    params: list
    length_scale: jax.Array
    min_approach: jax.Array

    @property
    def goal(self) -> jax.Array:
        return self.attractor.goal

    def with_goal(self, goal: jax.Array) -> LearnedBaseDS:
        return self.replace(attractor=self.attractor.with_goal(goal))  # pyright: ignore[reportAttributeAccessIssue]  (flax.struct.dataclass adds replace at runtime)

    def correction(self, x: jax.Array) -> jax.Array:
        """The gated network output (..., 3): zero at the goal (quadratically)."""
        offset = (x - self.goal) / self.length_scale
        gate = -jnp.expm1(-jnp.sum(offset * offset, -1, keepdims=True))
        return gate * apply_mlp(self.params, offset)

    def __call__(self, x: jax.Array) -> jax.Array:
        raw = self.attractor(x) + self.correction(x)
        towards, r = safe_normalize(x - self.goal)  # unit vector goal -> x, and |x - g|
        radial = jnp.sum(towards * raw, -1)  # > 0 means moving away from the goal
        bound = self.min_approach * self.attractor.speed_at_distance(r)
        # Remove the excess of the outward radial speed over -bound. A smooth ramp
        # tau*softplus(z/tau) >= max(z, 0) keeps the guarantee and the vector field smooth;
        # tau shrinks with the bound, so the projection vanishes continuously at the goal.
        # Within ~1e-6 v_max / (rho K) of the goal it is switched off: there the gated
        # correction is ~r^2 against the attractor's ~r, and 1/tau^2 in the gradient of
        # z/tau would overflow (0 * inf = NaN at the goal itself).
        active = bound > 1e-6 * self.attractor.max_speed
        tau = jnp.where(active, 0.25 * bound, 1.0)
        excess = jnp.where(active, tau * jax.nn.softplus((radial + bound) / tau), 0.0)
        return raw - excess[..., None] * towards


def learned_base_ds(
    goal,
    key: jax.Array,
    *,
    hidden: Sequence[int] = (64, 64),
    gain: float = 1.0,
    max_speed: float = 1.0,
    length_scale: float = 0.2,
    min_approach: float = 0.3,
) -> LearnedBaseDS:
    """An untrained ``LearnedBaseDS`` (equal to its attractor until fitted)."""
    attractor = goal_attractor(goal, gain, max_speed)
    if not 0.0 < min_approach < 1.0:
        raise ValueError(f"min_approach must be in (0, 1), got {min_approach}")
    if not length_scale > 0:
        raise ValueError(f"length_scale must be > 0, got {length_scale}")
    dtype = attractor.goal.dtype
    params = init_mlp(key, (3, *hidden, 3), dtype)
    return LearnedBaseDS(attractor, params, jnp.asarray(length_scale, dtype), jnp.asarray(min_approach, dtype))


def demonstration_pairs(demos, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(x, x') pairs from demonstrations sampled every ``dt`` time units.

    demos: a sequence of arrays (T_i, 3) (unequal lengths allowed, T_i >= 2) or one array
    (D, T, 3). Velocities are second-order finite differences (central inside, one-sided
    at the ends). Returns x (N, 3), xdot (N, 3).
    """
    if not dt > 0:
        raise ValueError(f"dt must be > 0, got {dt}")
    if hasattr(demos, "ndim"):  # one array: (T, 3) is one demonstration, (D, T, 3) several
        demos = np.asarray(demos)
        demos = [demos] if demos.ndim == 2 else list(demos)
    arrays = [np.asarray(d, dtype=np.float64) for d in demos]
    if not arrays:
        raise ValueError("no demonstrations given")
    xs, vs = [], []
    for i, d in enumerate(arrays):
        if d.ndim != 2 or d.shape[1] != 3 or d.shape[0] < 2:
            raise ValueError(f"demonstration {i} must have shape (T, 3) with T >= 2, got {d.shape}")
        if not np.all(np.isfinite(d)):
            raise ValueError(f"demonstration {i} has non-finite values")
        xs.append(d)
        vs.append(np.gradient(d, dt, axis=0, edge_order=2 if d.shape[0] >= 3 else 1))
    return np.concatenate(xs), np.concatenate(vs)


def fit_base_ds(
    demos,
    goal,
    *,
    dt: float,
    steps: int = 2000,
    learning_rate: float = 3e-3,
    hidden: Sequence[int] = (64, 64),
    gain: float | None = None,
    max_speed: float | None = None,
    length_scale: float = 0.2,
    min_approach: float = 0.3,
    seed: int = 0,
) -> tuple[LearnedBaseDS, dict]:
    """Fits a ``LearnedBaseDS`` to demonstrations by velocity matching.

    demos: sequence of (T_i, 3) arrays or (D, T, 3), positions in world units sampled every
    ``dt`` time units; goal (3,). Minimises mean |ds(x) - x'|^2 over all (x, x') pairs with
    Adam for ``steps`` full-batch steps. The MLP weights and the attractor's gain and
    max_speed (through their logarithms, so they stay positive) are fitted; the goal, the
    gate length and ``min_approach`` are fixed. gain / max_speed default to values read off
    the demonstrations (max speed x 1.2; gain from the final approach).

    Returns (ds, info) with info = {"loss_initial", "loss_final", "loss_history" (steps,),
    "num_pairs"}; losses in (world units/time)^2.
    """
    goal = jnp.asarray(goal)
    if goal.shape != (3,) or not bool(jnp.all(jnp.isfinite(goal))):
        raise ValueError(f"goal must be a finite (3,) array, got {goal}")
    if steps <= 0:
        raise ValueError(f"steps must be > 0, got {steps}")
    x_np, v_np = demonstration_pairs(demos, dt)
    speeds = np.linalg.norm(v_np, axis=-1)
    if max_speed is None:
        max_speed = float(1.2 * speeds.max()) if speeds.max() > 0 else 1.0
    if gain is None:
        dist = np.linalg.norm(x_np - np.asarray(goal, np.float64), axis=-1)
        near = dist > 1e-6
        gain = float(np.median(speeds[near] / dist[near])) if near.any() else 1.0
        gain = gain if np.isfinite(gain) and gain > 0 else 1.0
    dtype = goal.dtype if jnp.issubdtype(goal.dtype, jnp.floating) else jnp.result_type(float)
    ds0 = learned_base_ds(
        goal.astype(dtype),
        jax.random.PRNGKey(seed),
        hidden=hidden,
        gain=gain,
        max_speed=max_speed,
        length_scale=length_scale,
        min_approach=min_approach,
    )
    x = jnp.asarray(x_np, dtype)
    v = jnp.asarray(v_np, dtype)

    trainable = {
        "params": ds0.params,
        "log_gain": jnp.log(ds0.attractor.gain),
        "log_max_speed": jnp.log(ds0.attractor.max_speed),
    }

    def build(t) -> LearnedBaseDS:
        attractor = ds0.attractor.replace(gain=jnp.exp(t["log_gain"]), max_speed=jnp.exp(t["log_max_speed"]))  # pyright: ignore[reportAttributeAccessIssue]  (flax.struct.dataclass adds replace at runtime)
        return ds0.replace(attractor=attractor, params=t["params"])  # pyright: ignore[reportAttributeAccessIssue]  (flax.struct.dataclass adds replace at runtime)

    def loss_fn(t):
        return jnp.mean(jnp.sum((build(t)(x) - v) ** 2, -1))

    optimizer = optax.adam(learning_rate)

    @jax.jit
    def train(t):
        def step(carry, _):
            t, opt_state = carry
            loss, grads = jax.value_and_grad(loss_fn)(t)
            updates, opt_state = optimizer.update(grads, opt_state, t)
            return (optax.apply_updates(t, updates), opt_state), loss

        (t, _), history = jax.lax.scan(step, (t, optimizer.init(t)), None, length=steps)
        return t, history, loss_fn(t)

    fitted, history, final = train(trainable)
    info = {
        "loss_initial": float(history[0]),
        "loss_final": float(final),
        "loss_history": np.asarray(history),
        "num_pairs": int(x.shape[0]),
    }
    return build(fitted), info
