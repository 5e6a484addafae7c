"""Batched, differentiable rollouts of a policy: fixed-step integration in ``lax.scan``.

``rollout(policy, start, steps=T, dt=dt)`` integrates x' = policy(x) from each start for T
steps and returns a ``Rollout`` pytree. It is jitted once per (steps, integrator,
remat_chunk, shapes, dtypes); new values of the start, goal, gains, dt, tolerance or field
parameters reuse the compiled program. It composes with the rest of JAX:

* ``jax.grad`` of any loss of the result, w.r.t. the start, ``policy.goal``, ``policy.k``,
  ``policy.beta``, the base-DS parameters or the field parameters, works unchanged;
* goals / gains: ``jax.vmap(lambda g: rollout(policy.with_goal(g), starts, ...))(goals)``
  and ``jax.vmap(lambda k: rollout(policy.replace(k=k), ...))(ks)``.

A trajectory that comes within ``goal_tolerance`` of the goal holds still from then on
(a mask inside the scan, no Python control flow), so every output has the same shape.
Long horizons with ``remat_chunk=C`` run as a scan over chunks of C steps, each under
``jax.checkpoint``: reverse mode then stores one carry per chunk plus one chunk's
intermediates, instead of every step's SIREN activations.
``rollout(..., mesh=make_mesh())`` splits the batch of starts over the mesh's devices
(``vger_jax.parallel``); each device integrates its own starts, with no communication.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vger_jax import progress as _progress
from vger_jax.numerics import concrete as _concrete
from vger_jax.numerics import safe_norm
from vger_jax.parallel import batch_map

INTEGRATORS = ("euler", "rk4")


@struct.dataclass
class Rollout:
    """Result of ``rollout``. Shapes for a batch of B starts (no B axis for one (3,) start).

    trajectories: (B, T+1, 3) world units, the start included;
    reached_step: (B,) int32, first index t with |x_t - goal| <= tolerance, -1 if never;
    path_length: (B,) world units, sum of step lengths (0 after the goal is reached);
    min_distance: (B,) world units, min of the policy's field over x_0..x_T;
    start_distance: (B,) the field at the start (signed when the field has ``.signed``);
    goal_distance: () the field at the goal (signed when available);
    final_goal_error: (B,) |x_T - goal|.
    """

    trajectories: jax.Array
    reached_step: jax.Array
    path_length: jax.Array
    min_distance: jax.Array
    start_distance: jax.Array
    goal_distance: jax.Array
    final_goal_error: jax.Array

    @property
    def reached(self) -> jax.Array:
        """(B,) bool: the trajectory came within the goal tolerance."""
        return self.reached_step >= 0


def _clearance(field: Any, x: jax.Array) -> jax.Array:
    """Signed distance where the field knows inside from outside, else unsigned."""
    return field.signed(x) if hasattr(field, "signed") else field(x)


def integrate_step(policy, x: jax.Array, dt, integrator: str = "euler") -> tuple[jax.Array, jax.Array]:
    """One fixed step of x' = policy(x) from x (..., 3): returns (x_next (..., 3), f(x) (...)).

    The distance f(x) comes from the first stage for free (one field evaluation per Euler
    step, four per RK4 step). A pure function: ``jax.jit(integrate_step, static_argnums=3)``
    is a single-step controller; closing over the policy instead of passing it saves the
    flattening of its parameters on every call.
    """
    k1, f = policy.velocity_and_distance(x)
    if integrator == "euler":
        return x + dt * k1, f
    if integrator != "rk4":
        raise ValueError(f"integrator must be one of {INTEGRATORS}, got {integrator!r}")
    k2 = policy(x + 0.5 * dt * k1)
    k3 = policy(x + 0.5 * dt * k2)
    k4 = policy(x + dt * k3)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4), f


def make_step_function(policy, *, dt: float, integrator: str = "euler"):
    """A jitted single-step controller x (..., 3) -> (x_next (..., 3), f(x) (...)).

    The policy is closed over (its values become constants of the compiled step), which
    is the lowest-latency way to call the policy once per control tick: no parameter
    flattening per call. A new policy needs a new step function (and a compile).
    """
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator must be one of {INTEGRATORS}, got {integrator!r}")
    concrete = _concrete(dt)
    if np.ndim(dt) != 0 or concrete is None or not (np.isfinite(concrete) and concrete > 0):
        raise ValueError(f"dt must be a finite scalar > 0, got {dt!r}")
    return jax.jit(lambda x: integrate_step(policy, x, dt, integrator))


def _rollout_one(
    policy,
    start,
    dt,
    goal_tolerance,
    token=None,
    *,
    steps: int,
    integrator: str,
    remat_chunk: int | None,
    progress_every: int = 0,
) -> dict:
    """One start (3,) -> the per-start fields of a ``Rollout``, without batch axis."""
    goal = policy.goal
    # The tolerance is in the policy's frame (``MetricPolicy.frame_scale`` world units each).
    goal_tolerance = goal_tolerance * jnp.asarray(getattr(policy, "frame_scale", 1.0), goal_tolerance.dtype)

    def step(carry, t):
        x, done, reached, length, min_f = carry
        x_new, f = integrate_step(policy, x, dt, integrator)
        # The policy may compute in a wider dtype than the state (e.g. float64 field
        # parameters); the carry keeps the state's dtype so the scan stays well typed.
        x_new, f = x_new.astype(x.dtype), f.astype(x.dtype)
        x_next = jnp.where(done, x, x_new)
        length = length + jnp.where(done, 0.0, safe_norm(x_new - x))
        near = safe_norm(x_next - goal) <= goal_tolerance
        reached = jnp.where(~done & near, t + 1, reached)
        return (x_next, done | near, reached, length, jnp.minimum(min_f, f)), x_next

    done0 = safe_norm(start - goal) <= goal_tolerance
    zero = jnp.zeros((), start.dtype)
    carry = (start, done0, jnp.where(done0, 0, -1).astype(jnp.int32), zero, jnp.asarray(jnp.inf, start.dtype))
    times = jnp.arange(steps, dtype=jnp.int32)
    if remat_chunk is None or remat_chunk >= steps:
        carry, xs = _progress.token_scan(step, carry, times, token=token, every=progress_every)
    else:
        n_chunks, remainder = divmod(steps, remat_chunk)

        # The default checkpoint policy saves only the chunk's input carry; the backward
        # pass recomputes the chunk. prevent_cse=False is safe (and faster) under scan.
        @functools.partial(jax.checkpoint, prevent_cse=False)
        def chunk(c, ts):
            c, ys = jax.lax.scan(step, c, ts)
            if progress_every and token is not None:  # one report per checkpointed chunk
                jax.debug.callback(_progress._dispatch, jnp.stack([jnp.asarray(token, jnp.int32), ts[-1] + 1]))
            return c, ys

        carry, xs = jax.lax.scan(chunk, carry, times[: n_chunks * remat_chunk].reshape(n_chunks, remat_chunk))
        xs = xs.reshape(n_chunks * remat_chunk, 3)
        if remainder:
            carry, xs_tail = chunk(carry, times[n_chunks * remat_chunk :])
            xs = jnp.concatenate([xs, xs_tail], 0)
    x_final, _, reached, length, min_f = carry
    min_f = jnp.minimum(min_f, policy.field(x_final).astype(min_f.dtype))
    return {
        "trajectories": jnp.concatenate([start[None], xs], 0),
        "reached_step": reached,
        "path_length": length,
        "min_distance": min_f,
        "start_distance": _clearance(policy.field, start),
        "final_goal_error": safe_norm(x_final - goal),
    }


def _rollout_impl(
    policy, start, dt, goal_tolerance, token, *, steps, integrator, remat_chunk, progress_every=0
) -> Rollout:
    _TRACE_COUNT[0] += 1  # trace-time side effect: lets tests assert there is no recompilation
    one = lambda s: _rollout_one(
        policy,
        s,
        dt,
        goal_tolerance,
        token,
        steps=steps,
        integrator=integrator,
        remat_chunk=remat_chunk,
        progress_every=progress_every,
    )
    per_start = one(start) if start.ndim == 1 else jax.vmap(one)(start)
    return Rollout(goal_distance=_clearance(policy.field, policy.goal), **per_start)


def _rollout_rows(
    policy, start, dt, goal_tolerance, token, *, steps, integrator, remat_chunk, progress_every=0
) -> dict:
    """The per-start fields for a batch of starts (B, 3): what ``batch_map`` shards."""
    _TRACE_COUNT[0] += 1
    one = lambda s: _rollout_one(
        policy,
        s,
        dt,
        goal_tolerance,
        token,
        steps=steps,
        integrator=integrator,
        remat_chunk=remat_chunk,
        progress_every=progress_every,
    )
    return jax.vmap(one)(start)


_TRACE_COUNT = [0]
_rollout_jit = jax.jit(_rollout_impl, static_argnames=("steps", "integrator", "remat_chunk", "progress_every"))
_goal_distance_jit = jax.jit(lambda field, goal: _clearance(field, goal))


def rollout(
    policy,
    start,
    *,
    steps: int = 500,
    dt: float | jax.Array = 0.01,
    integrator: str = "euler",
    goal_tolerance: float | jax.Array = 1e-2,
    remat_chunk: int | None = None,
    mesh=None,
    progress_fn: _progress.ProgressFn | None = None,
    progress_every: int = 0,
) -> Rollout:
    """Integrates x' = policy(x) from ``start`` for ``steps`` fixed steps of ``dt``.

    policy: a pytree callable as policy(x) (..., 3) -> (..., 3) with ``.goal`` (3,),
        ``.field`` and ``.velocity_and_distance`` (a ``MetricPolicy``).
    start: (B, 3) or (3,) world units. dt: time units (> 0). steps: T > 0 (static).
    integrator: "euler" (one field evaluation per step) or "rk4" (four).
    goal_tolerance: policy units (>= 0; world units times ``policy.frame_scale``, which is 1
        for world-frame policies and a UDF's scale for field-frame ones); within it a
        trajectory holds still.
    remat_chunk: if set, checkpoint every chunk of this many steps (bounded memory for
        reverse-mode gradients over long horizons); None: plain scan.
    mesh: a ``jax.sharding.Mesh`` (``vger_jax.parallel.make_mesh()``) to split the starts
        (B, 3) over its devices, the policy replicated; a batch that the device count does
        not divide is padded and cut back (``vger_jax.parallel.batch_map``). None: one device.
    progress_fn: called as ``progress_fn(done, total)`` on the host from inside the compiled
        scan (``vger_jax.progress``; e.g. a ``ProgressBar``), total = steps; the hook is not
        part of the compiled program's key (a registered token is passed instead), so a new
        hook does not recompile; the call then waits for the result. None: no callback is
        compiled in. With ``remat_chunk`` it reports once per chunk; under a mesh each device
        reports (a ``ProgressBar`` shows the largest step).
    progress_every: steps between reports (static); 0: about ``progress.DEFAULT_UPDATES``
        reports per rollout.

    Validation happens here, before tracing, with ValueErrors that name the argument; values
    that are tracers (inside the caller's jit/vmap/grad) are checked for shape only.
    Returns a ``Rollout``; see ``check_problem`` for starts or goals inside obstacles.
    """
    if not isinstance(steps, (int, np.integer)) or isinstance(steps, bool) or steps <= 0:
        raise ValueError(f"steps must be a positive int, got {steps!r}")
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator must be one of {INTEGRATORS}, got {integrator!r}")
    if remat_chunk is not None and (not isinstance(remat_chunk, (int, np.integer)) or remat_chunk <= 0):
        raise ValueError(f"remat_chunk must be None or a positive int, got {remat_chunk!r}")
    start = jnp.asarray(start)
    if start.ndim not in (1, 2) or start.shape[-1] != 3 or (start.ndim == 2 and start.shape[0] == 0):
        raise ValueError(f"start must have shape (3,) or (B, 3) with B >= 1, got {start.shape}")
    goal = jnp.asarray(policy.goal)
    if goal.shape != (3,):
        raise ValueError(f"policy.goal must have shape (3,), got {goal.shape}")
    # The state takes the wider of the start's and the goal's float types.
    start = start.astype(
        jnp.result_type(start.dtype, goal.dtype, float)
        if not jnp.issubdtype(start.dtype, jnp.floating)
        else jnp.result_type(start.dtype, goal.dtype)
    )
    for name, value in (("start", start), ("policy.goal", goal)):
        concrete = _concrete(value)
        if concrete is not None and not np.all(np.isfinite(concrete)):
            raise ValueError(f"{name} must be finite, got non-finite values in {name} (shape {concrete.shape})")
    for name, value, lower_ok in (("dt", dt, False), ("goal_tolerance", goal_tolerance, True)):
        if np.ndim(value) != 0:
            raise ValueError(f"{name} must be a scalar, got shape {np.shape(value)}")
        concrete = _concrete(value)
        if concrete is not None and not (np.isfinite(concrete) and (concrete >= 0 if lower_ok else concrete > 0)):
            raise ValueError(f"{name} must be finite and {'>= 0' if lower_ok else '> 0'}, got {concrete}")
    dt = jnp.asarray(dt, start.dtype)
    goal_tolerance = jnp.asarray(goal_tolerance, start.dtype)
    if (
        hasattr(getattr(policy, "base", None), "unreachable_starts")
        and _concrete(start) is not None
        and _concrete(goal) is not None
    ):
        # Geodesic guidance knows which starts connect to the goal: none is a clear error.
        # Skipped under a trace whose values are not known (they are checked outside it).
        from vger_jax.policy.guidance import require_reachable

        try:
            with jax.ensure_compile_time_eval():
                require_reachable(policy.base, start)
        except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
            pass
    if progress_fn is not None and not callable(progress_fn):
        raise TypeError(f"progress_fn must be callable(done, total) or None, got {progress_fn!r}")
    if not isinstance(progress_every, (int, np.integer)) or isinstance(progress_every, bool) or progress_every < 0:
        raise ValueError(f"progress_every must be an int >= 0, got {progress_every!r}")
    every = 0 if progress_fn is None else min(int(steps), int(progress_every) or _progress.default_every(int(steps)))
    static = {
        "steps": int(steps),
        "integrator": integrator,
        "remat_chunk": None if remat_chunk is None else int(remat_chunk),
        "progress_every": every,
    }
    token = _progress.HOOKS.register(progress_fn, int(steps)) if progress_fn is not None else 0
    traced = False
    try:
        token_array = jnp.asarray(token, jnp.int32)
        if mesh is not None:
            if start.ndim != 2:
                raise ValueError(f"rollout with a mesh needs a batch of starts (B, 3), got shape {start.shape}")
            rows = batch_map(
                _rollout_rows,
                policy,
                start,
                dt,
                goal_tolerance,
                token_array,
                mesh=mesh,
                in_axes=(None, 0, None, None, None),
                static=static,
            )
            result = Rollout(goal_distance=_goal_distance_jit(policy.field, policy.goal), **rows)
        else:
            result = _rollout_jit(policy, start, dt, goal_tolerance, token_array, **static)
        if progress_fn is not None:
            traced = any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree.leaves(result))  # pyright: ignore[reportAttributeAccessIssue]  (jax.core is public at runtime)
            if not traced:
                jax.block_until_ready(result)
    finally:
        if progress_fn is not None and not traced:
            _progress.HOOKS.release(token)
    return result


@jax.jit
def _problem_values(field, starts, goal):
    """Clearances of the starts (B,) and goal (), and the field's gradient at the starts."""
    grad = jax.vmap(jax.grad(lambda p: field(p)))(starts)
    return _clearance(field, starts), _clearance(field, goal), grad


def check_problem(policy, start, *, goal_tolerance: float = 1e-2, contact_tolerance: float = 1e-3) -> list[str]:
    """Human-readable warnings about a rollout problem; empty when nothing is wrong.

    Evaluates the field (signed when it has ``.signed``) at the starts (B, 3) or (3,) and the
    goal, on the host. Reports starts inside an obstacle or within ``contact_tolerance``
    (world units) of a surface (the metric blocks motion along the normal there, so they may
    stay stuck), a goal inside or on an obstacle (trajectories stop at the surface and never
    reach it), starts already within ``goal_tolerance`` of the goal (they hold still from
    step 0), and starts where the field has no gradient (no avoidance there).
    """
    starts = np.atleast_2d(np.asarray(start, dtype=np.float64))
    goal = np.asarray(policy.goal, dtype=np.float64)
    field = policy.field
    warnings: list[str] = []

    def where(idx):
        shown = ", ".join(str(int(i)) for i in idx[:10])
        return f"{len(idx)} of {len(starts)} start(s) (indices {shown}{', ...' if len(idx) > 10 else ''})"

    has_sign = hasattr(field, "signed")
    dtype = jnp.asarray(policy.goal).dtype
    d_start, d_goal, grad = _problem_values(field, jnp.asarray(starts, dtype), jnp.asarray(goal, dtype))
    d_start, d_goal, grad = np.asarray(d_start, np.float64), float(d_goal), np.asarray(grad)
    inside = np.flatnonzero(d_start < -contact_tolerance) if has_sign else np.array([], int)
    touching = (
        np.flatnonzero(np.abs(d_start) <= contact_tolerance)
        if has_sign
        else np.flatnonzero(d_start <= contact_tolerance)
    )
    if len(inside):
        warnings.append(
            f"{where(inside)} inside an obstacle (signed distance down to {d_start[inside].min():.4g}); the metric cannot push them out"
        )
    if len(touching):
        warnings.append(
            f"{where(touching)} within {contact_tolerance:g} of a surface; motion along the normal is blocked there, they may stay stuck"
        )
    if not np.all(np.isfinite(d_start)):
        warnings.append(f"{where(np.flatnonzero(~np.isfinite(d_start)))} where the field is not finite")
    if has_sign and d_goal < -contact_tolerance:
        warnings.append(
            f"goal {goal.tolist()} is inside an obstacle (signed distance {d_goal:.4g}); trajectories stop at the surface and cannot reach it"
        )
    elif abs(d_goal) <= contact_tolerance or (not has_sign and d_goal <= contact_tolerance):
        warnings.append(
            f"goal {goal.tolist()} is on a surface (distance {d_goal:.4g}); the final approach is blocked along the normal"
        )
    at_goal = np.flatnonzero(np.linalg.norm(starts - goal, axis=-1) <= goal_tolerance)
    if len(at_goal):
        warnings.append(
            f"{where(at_goal)} already within the goal tolerance {goal_tolerance:g}; they hold still from step 0"
        )
    flat = np.flatnonzero(np.linalg.norm(grad, axis=-1) <= 1e-12)
    if len(flat):
        warnings.append(f"{where(flat)} where the field's gradient is zero; no avoidance acts there")
    return warnings
