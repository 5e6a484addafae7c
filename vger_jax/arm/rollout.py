"""Batched, differentiable joint-space rollouts: vmap over start configurations x lax.scan.

``arm_rollout(arm, controller, q0, steps=T, dt=dt)`` runs T control steps from each start:

* kinematic (default): q_{t+1} = q_t + dt q'_t with q'_t from ``joint_velocity``; the limits
  there make every q_t lie within the joint limits exactly;
* ``dynamics=True``: MJX steps the arm's dynamics. Each control period the controller reads
  the measured q, and the model's servos get ctrl = [q_ref, q'_cmd] with
  q_ref = clip(q + dt q'_cmd) (position servos) and q'_cmd (velocity servos), for
  dt / timestep physics steps (the model's gravity is compensated, gravcomp). The tracking
  error q_{t+1} - q_ref,t and q'_{t+1} - q'_cmd,t is recorded.

Jitted once per (arm model, its kinematics method (``Arm.kinematics``), avoidance mode, steps,
dynamics, substeps, recording, shapes, dtypes, field/clearance pytree structure); new starts,
goals, gains, base poses, dt or field parameters reuse the compiled program. ``jax.grad`` of any loss of the result w.r.t. q0,
the goal, the controller's gains, the base pose or the field parameters works unchanged.
``arm_rollout(..., mesh=make_mesh())`` splits the batch of starts over the mesh's devices
(``vger_jax.parallel``).

``arm_rollout(..., progress_fn=f)`` calls ``f(step, total)`` on the host from inside the
compiled scan, every ``progress_every`` steps counted back from the last (the scan runs in
chunks of ``progress_every`` steps with one ``jax.debug.callback`` after each; without
``progress_fn`` it is the plain scan, with no callback compiled in). The program takes a
per-call token, not the function, so a new ``f`` reuses the compiled program; the token looks
``f`` up in a registry on the host. Under a mesh only the first shard's reports are kept;
reports that arrive late or twice are dropped, so ``f`` sees increasing steps (after the
last step, the first report step starts over: an outer jit's next execution).
"""

from __future__ import annotations

import itertools
import threading
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vger_jax.arm.control import ArmController, joint_velocity
from vger_jax.arm.kinematics import forward_kinematics
from vger_jax.arm.model import Arm, check_configuration
from vger_jax.numerics import concrete as _concrete
from vger_jax.numerics import safe_norm
from vger_jax.parallel import batch_map


@struct.dataclass
class ArmRollout:
    """Result of ``arm_rollout`` for B starts (no B axis for a single (n,) start).

    joints: (B, T+1, n) rad, measured configurations, the start included;
    joint_velocities: (B, T, n) rad/s, the commanded (limited) joint velocities;
    ee_path: (B, T+1, 3) m, end-effector positions; ee_velocity: (B, T, 3) m/s, the policy's
    modulated end-effector velocity at each step (the task-space command);
    sphere_paths: (B, T+1, S, 3) m sphere centres, or None when not recorded;
    min_sphere_distance: (B, S) m, min over the path of the controller's field at each sphere
        centre minus its radius; min_ee_distance: (B,) m, the same at the end effector;
    min_sphere_clearance: (B, S) m, the same against ``clearance_field`` (signed where it has
        ``.signed``: negative = penetration), or None when no clearance field was given;
    reached_step: (B,) int32, first t with |ee_t - goal| <= tolerance, -1 if never;
    final_ee_error: (B,) m, |ee_T - goal|;
    tracking_error: (B, T, n) rad, q_{t+1} - q_ref,t (dynamics only, else None);
    velocity_tracking_error: (B, T, n) rad/s, q'_{t+1} - q'_cmd,t (dynamics only, else None).
    """

    joints: jax.Array
    joint_velocities: jax.Array
    ee_path: jax.Array
    ee_velocity: jax.Array
    sphere_paths: Any
    min_sphere_distance: jax.Array
    min_ee_distance: jax.Array
    min_sphere_clearance: Any
    reached_step: jax.Array
    final_ee_error: jax.Array
    tracking_error: Any
    velocity_tracking_error: Any

    @property
    def reached(self) -> jax.Array:
        return self.reached_step >= 0


# progress_every=0: about this many reports over the run. One host callback costs 0.3-1.3 ms of
# CPU on the 2-core dev machine (more for a larger batch); the chunked scan itself ~0-4 %
# (experiments/bench_arm_progress.py measures both; BENCHMARKS.md, progress overhead).
PROGRESS_REPORTS = 20


class _ProgressRegistry:
    """Host side of the in-scan progress reports: token -> [progress_fn, first step, total, last step shown]."""

    def __init__(self):
        self._lock = threading.Lock()
        self._entries: dict[int, list] = {}
        self._tokens = itertools.count(1)

    def register(self, progress_fn: Callable[[int, int], None], first_step: int, total: int) -> int:
        """A new token for ``progress_fn``, whose program reports ``first_step`` first and
        ``total`` last."""
        with self._lock:
            token = next(self._tokens) % (2**31 - 1)
            self._entries[token] = [progress_fn, int(first_step), int(total), 0]
            return token

    def release(self, token: int) -> None:
        with self._lock:
            self._entries.pop(token, None)

    def report(self, token: int, step: int) -> None:
        with self._lock:
            entry = self._entries.get(token)
            if entry is None:
                return
            progress_fn, first, total, last = entry
            # Increasing steps only (several devices report each step; late ones are dropped);
            # after the last step, the first one again starts the next execution.
            if not (step > last or (last == total and step == first)):
                return
            entry[3] = step
        progress_fn(step, total)

    def __len__(self) -> int:
        return len(self._entries)


_PROGRESS = _ProgressRegistry()


def _report_progress(report) -> None:
    token, step, shard = np.asarray(report).tolist()  # not iterating the jax.Array: one op per element
    if shard == 0:  # under a mesh every device reports; the first one speaks for all
        _PROGRESS.report(token, step)


def _signed_or_unsigned(field: Any, x: jax.Array) -> jax.Array:
    return field.signed(x) if hasattr(field, "signed") else field(x)


def _scan_with_reports(step, carry0, steps: int, every: int, token, axes: tuple = ()) -> tuple[Any, Any]:
    """``lax.scan(step, carry0, arange(steps))``, reporting progress every ``every`` steps.

    every = 0: the plain scan. Otherwise, when ``every`` does not divide ``steps``, first a
    scan of the ``steps % every`` leading steps (no report), then a scan over chunks of
    ``every`` steps, each an inner scan followed by one ``jax.debug.callback``: reports after
    steps r + every, r + 2 every, ..., steps. The step itself is unchanged (no per-step
    ``cond``) and every callback sits inside the loop: one after the loop, whose value does
    not depend on the loop, was seen to run before it (unordered callbacks; ordered ones are
    refused on more than one device). The step numbers and the token are not batched (vmap
    over starts), so there is one host call per report (per device under a mesh, whose
    ``axes`` give the shard's index: the host keeps shard 0's); its one argument is the array
    (token, steps done, shard), because each argument of a callback costs a host transfer
    (~55 vs ~130 us of CPU for three scalars, measured on the dev CPU).
    """
    ts = jnp.arange(steps, dtype=jnp.int32)
    if not every:
        return jax.lax.scan(step, carry0, ts)
    every = min(every, steps)
    full, rest = divmod(steps, every)

    def chunk(carry, chunk_ts):
        carry, outs = jax.lax.scan(step, carry, chunk_ts)
        shard = jax.lax.axis_index(axes) if axes else 0
        report = jnp.stack([jnp.asarray(token, jnp.int32), chunk_ts[-1] + 1, jnp.asarray(shard, jnp.int32)])
        jax.debug.callback(_report_progress, report)
        return carry, outs

    carry, head = jax.lax.scan(step, carry0, ts[:rest]) if rest else (carry0, None)
    carry, outs = jax.lax.scan(chunk, carry, ts[rest:].reshape(full, every))
    outs = jax.tree.map(lambda o: o.reshape((full * every,) + o.shape[2:]), outs)
    if rest:
        outs = jax.tree.map(lambda a, b: jnp.concatenate([a, b], 0), head, outs)
    return carry, outs


def _rollout_one(
    arm: Arm,
    controller: ArmController,
    q0,
    dt,
    goal_tolerance,
    clearance_field,
    progress_token,
    *,
    steps: int,
    dynamics: bool,
    substeps: int,
    record_spheres: bool,
    progress_every: int,
    progress_axes: tuple = (),
) -> dict:
    goal = controller.policy.goal.astype(q0.dtype)
    lower, upper = arm.q_lower.astype(q0.dtype), arm.q_upper.astype(q0.dtype)
    n_spheres = arm.n_spheres
    radius = arm.sphere_radius.astype(q0.dtype)

    if dynamics:
        from vger_jax.arm.model import import_mjx

        mjx = import_mjx()

        model = arm.spec.mjx_model(q0.dtype)
        zeros = jnp.zeros_like(q0)
        state0 = mjx.make_data(model).replace(qpos=q0, qvel=zeros, ctrl=jnp.concatenate([q0, zeros]))
    else:
        state0 = q0

    def measured(state):
        return state.qpos if dynamics else state

    def advance(state, qdot):
        if not dynamics:
            # The clip only absorbs rounding: enforce_limits already kept q + dt q' inside.
            return jnp.clip(state + dt * qdot, lower, upper), None
        q = state.qpos
        q_ref = jnp.clip(q + dt * qdot, lower, upper)
        state = state.replace(ctrl=jnp.concatenate([q_ref, qdot]))
        state = jax.lax.fori_loop(0, substeps, lambda _, d: mjx.step(model, d), state)
        return state, (state.qpos - q_ref, state.qvel - qdot)

    def clearance(points):
        return _signed_or_unsigned(clearance_field, points).astype(q0.dtype) - radius

    def step(carry, t):
        state, reached, min_sphere, min_ee, min_clear = carry
        q = measured(state)
        control = joint_velocity(arm, controller, q, dt)
        kin = control.kinematics
        near = safe_norm(kin.ee_position - goal) <= goal_tolerance
        reached = jnp.where((reached < 0) & near, t, reached)
        min_sphere = jnp.minimum(min_sphere, control.sphere_distance)
        min_ee = jnp.minimum(min_ee, control.ee_distance)
        if clearance_field is not None:
            min_clear = jnp.minimum(min_clear, clearance(kin.sphere_positions))
        new_state, errors = advance(state, control.qdot)
        out = {"joints": q, "qdot": control.qdot, "ee": kin.ee_position, "ee_velocity": control.ee_velocity}
        if record_spheres:
            out["spheres"] = kin.sphere_positions
        if dynamics:
            out["tracking"], out["velocity_tracking"] = errors  # pyright: ignore[reportGeneralTypeIssues]  (with dynamics, advance returns both errors)
        return (new_state, reached, min_sphere, min_ee, min_clear), out

    inf = jnp.asarray(jnp.inf, q0.dtype)
    carry0 = (state0, jnp.asarray(-1, jnp.int32), jnp.full((n_spheres,), inf), inf, jnp.full((n_spheres,), inf))
    carry, outs = _scan_with_reports(step, carry0, steps, progress_every, progress_token, progress_axes)
    state, reached, min_sphere, min_ee, min_clear = carry
    q_final = measured(state)
    # The final configuration's kinematics and field values close the path.
    kin = forward_kinematics(arm, q_final)
    final_points = jnp.concatenate([kin.sphere_positions, kin.ee_position[None]], 0)
    final_distance = controller.policy.field(final_points).astype(q0.dtype)
    min_sphere = jnp.minimum(min_sphere, final_distance[:-1] - radius)
    min_ee = jnp.minimum(min_ee, final_distance[-1])
    final_error = safe_norm(kin.ee_position - goal)
    reached = jnp.where((reached < 0) & (final_error <= goal_tolerance), steps, reached)
    result = {
        "joints": jnp.concatenate([outs["joints"], q_final[None]], 0),
        "joint_velocities": outs["qdot"],
        "ee_path": jnp.concatenate([outs["ee"], kin.ee_position[None]], 0),
        "ee_velocity": outs["ee_velocity"],
        "sphere_paths": jnp.concatenate([outs["spheres"], kin.sphere_positions[None]], 0) if record_spheres else None,
        "min_sphere_distance": min_sphere,
        "min_ee_distance": min_ee,
        "min_sphere_clearance": (
            jnp.minimum(min_clear, clearance(kin.sphere_positions)) if clearance_field is not None else None
        ),
        "reached_step": reached,
        "final_ee_error": final_error,
        "tracking_error": outs["tracking"] if dynamics else None,
        "velocity_tracking_error": outs["velocity_tracking"] if dynamics else None,
    }
    return result


def _rollout_impl(
    arm,
    controller,
    q0,
    dt,
    goal_tolerance,
    clearance_field,
    progress_token,
    *,
    steps,
    dynamics,
    substeps,
    record_spheres,
    progress_every,
    progress_axes=(),
):
    _TRACE_COUNT[0] += 1  # trace-time side effect: lets tests assert there is no recompilation
    one = lambda q: _rollout_one(
        arm,
        controller,
        q,
        dt,
        goal_tolerance,
        clearance_field,
        progress_token,
        steps=steps,
        dynamics=dynamics,
        substeps=substeps,
        record_spheres=record_spheres,
        progress_every=progress_every,
        progress_axes=progress_axes,
    )
    per_start = one(q0) if q0.ndim == 1 else jax.vmap(one)(q0)
    return ArmRollout(**per_start)


_TRACE_COUNT = [0]
_rollout_jit = jax.jit(
    _rollout_impl, static_argnames=("steps", "dynamics", "substeps", "record_spheres", "progress_every")
)


def arm_rollout(
    arm: Arm,
    controller: ArmController,
    q0,
    *,
    steps: int = 500,
    dt: float | jax.Array = 0.01,
    dynamics: bool = False,
    goal_tolerance: float | jax.Array = 0.01,
    clearance_field: Any = None,
    record_spheres: bool = True,
    mesh=None,
    progress_fn: Callable[[int, int], None] | None = None,
    progress_every: int = 0,
) -> ArmRollout:
    """Runs ``steps`` control steps of period ``dt`` (s) from each start configuration.

    arm: an ``Arm`` (``load_arm``); controller: an ``ArmController`` (``make_controller``);
    q0: (n,) or (B, n) rad, within the joint limits (a concrete q0 outside them raises
    ``JointLimitError`` naming the joints). steps: T > 0 (static).
    dynamics: step MJX dynamics with the model's servos instead of integrating q'
        kinematically; dt must then be a whole number of the model's timesteps.
    goal_tolerance: m, for ``reached_step``.
    clearance_field: the exact scene geometry (a field with ``.signed`` for penetration
        depths), evaluated at every sphere every step for ``min_sphere_clearance``; None:
        not evaluated.
    record_spheres: keep the sphere centres along the path (B, T+1, S, 3); turn off for
        large batches (the minima are kept either way).
    mesh: a ``jax.sharding.Mesh`` (``vger_jax.parallel.make_mesh()``) to split the starts
        (B, n) over its devices, everything else replicated; a batch that the device count
        does not divide is padded and cut back (``vger_jax.parallel.batch_map``). None: one
        device.
    progress_fn: called as ``progress_fn(step, total)`` on the host from inside the compiled
        scan (total = steps), after steps r + k progress_every (r = steps % progress_every,
        k = 1, 2, ...), so the last report is steps; increasing steps; None (default): no
        callback is compiled in. The call then waits for
        the result (so every report has arrived when it returns). Under an outer jit the
        function given at trace time stays registered and is called by each execution.
    progress_every: steps between reports (static); 0 (default): every
        max(1, steps // PROGRESS_REPORTS) steps. One that does not divide ``steps`` compiles
        the step a second time, for the r leading steps.
    """
    if not isinstance(steps, (int, np.integer)) or isinstance(steps, bool) or steps <= 0:
        raise ValueError(f"steps must be a positive int, got {steps!r}")
    q0 = jnp.asarray(q0)
    if not jnp.issubdtype(q0.dtype, jnp.floating):
        q0 = q0.astype(jnp.result_type(float))
    concrete = _concrete(q0)
    if concrete is not None:
        check_configuration(arm, concrete)
    elif q0.ndim not in (1, 2) or q0.shape[-1] != arm.n_joints:
        raise ValueError(f"q0 must have shape ({arm.n_joints},) or (B, {arm.n_joints}), got {q0.shape}")
    for name, value, lower_ok in (("dt", dt, False), ("goal_tolerance", goal_tolerance, True)):
        if np.ndim(value) != 0:
            raise ValueError(f"{name} must be a scalar, got shape {np.shape(value)}")
        c = _concrete(value)
        if c is not None and not (np.isfinite(c) and (c >= 0 if lower_ok else c > 0)):
            raise ValueError(f"{name} must be finite and {'>= 0' if lower_ok else '> 0'}, got {c}")
    if progress_fn is not None and not callable(progress_fn):
        raise TypeError(f"progress_fn must be callable(step, total) or None, got {progress_fn!r}")
    if not isinstance(progress_every, (int, np.integer)) or isinstance(progress_every, bool) or progress_every < 0:
        raise ValueError(f"progress_every must be an int >= 0, got {progress_every!r}")
    every = 0
    if progress_fn is not None:
        every = int(progress_every) or max(1, int(steps) // PROGRESS_REPORTS)
    substeps = 0
    if dynamics:
        if not arm.spec.has_servos:
            from vger_jax.arm.model import CONVENTIONS_DOC, ArmModelError

            raise ArmModelError(
                f"dynamics=True needs the model's servos ({arm.n_joints} position then {arm.n_joints} velocity "
                f"actuators, {CONVENTIONS_DOC}); {arm.spec.path} has none"
            )
        c = _concrete(dt)
        if c is None:
            raise ValueError("dynamics=True needs a concrete dt (it sets the number of physics steps)")
        timestep = float(arm.spec.mj_model.opt.timestep)
        substeps = int(round(float(c) / timestep))
        if substeps < 1 or abs(substeps * timestep - float(c)) > 1e-9:
            raise ValueError(f"with dynamics=True, dt must be a multiple of the model timestep {timestep}, got {c}")
    dt = jnp.asarray(dt, q0.dtype)
    goal_tolerance = jnp.asarray(goal_tolerance, q0.dtype)
    if mesh is not None and q0.ndim != 2:
        raise ValueError(f"arm_rollout with a mesh needs a batch of starts (B, {arm.n_joints}), got shape {q0.shape}")
    static = {
        "steps": int(steps),
        "dynamics": bool(dynamics),
        "substeps": substeps,
        "record_spheres": bool(record_spheres),
        "progress_every": every,
    }
    token = 0
    if progress_fn is not None:
        chunk = min(every, int(steps))
        token = _PROGRESS.register(progress_fn, int(steps) % chunk + chunk, int(steps))  # the first report's step
    traced = False
    try:
        token_array = jnp.asarray(token, jnp.int32)
        if mesh is not None:
            axes = tuple(mesh.axis_names) if every else ()  # batch_map splits over all of them
            result = batch_map(
                _rollout_impl,
                arm,
                controller,
                q0,
                dt,
                goal_tolerance,
                clearance_field,
                token_array,
                mesh=mesh,
                in_axes=(None, None, 0, None, None, None, None),
                static={**static, "progress_axes": axes},
            )
        else:
            result = _rollout_jit(arm, controller, q0, dt, goal_tolerance, clearance_field, token_array, **static)
        if progress_fn is not None:
            traced = any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree.leaves(result))  # pyright: ignore[reportAttributeAccessIssue]  (jax.core is not re-exported by jax's __init__)
            if not traced:
                jax.block_until_ready(result)
    finally:
        if progress_fn is not None and not traced:
            _PROGRESS.release(token)
    return result


__all__ = ["ArmRollout", "arm_rollout"]
