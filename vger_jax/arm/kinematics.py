"""Forward kinematics in MJX: end-effector and link-sphere positions and their Jacobians.

One call of ``forward_kinematics(arm, q)`` runs ``mjx.kinematics`` and ``mjx.com_pos`` once
and ``mjx.jac`` at every site (the S collision spheres and the end effector). ``mjx.jac``
was chosen over ``jax.jacfwd`` of the positions by measurement on this 2-core CPU
(batch 256, model closed over): planar3 1.1 vs 3.9 us per configuration, Panda 4.5 vs
27.8 us, compile 3.2 vs 11.8 s. ``mjx.jac`` returns (nv, 3), the transpose of C MuJoCo's
``mj_jacSite`` (3, nv); the arrays here follow C MuJoCo, (3, n).

Everything is in the world frame: positions p_w = R p_b + t and Jacobians J_w = R J_b for
the arm's base pose (R, t), which are traced arrays, so gradients reach the base pose and a
new pose reuses the compiled program. ``link_positions`` (host, C MuJoCo) gives the body
origins along the chain for figures.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vger_jax.arm.model import Arm


@struct.dataclass
class ArmKinematics:
    """Kinematics at a configuration. Leading axes (...) are those of q.

    ee_position: (..., 3) m; ee_jacobian: (..., 3, n) m/rad;
    sphere_positions: (..., S, 3) m (sphere centres); sphere_jacobians: (..., S, 3, n) m/rad.
    """

    ee_position: jax.Array
    ee_jacobian: jax.Array
    sphere_positions: jax.Array
    sphere_jacobians: jax.Array


def _site_kinematics(arm: Arm, q: jax.Array) -> tuple[jax.Array, jax.Array]:
    """One configuration q (n,) -> positions (P, 3) and Jacobians (P, 3, n) in the base frame
    for the P = S + 1 sites (the spheres, then the end effector)."""
    from vger_jax.arm.model import import_mjx

    mjx = import_mjx()

    spec = arm.spec
    model = spec.mjx_model(q.dtype)
    data = mjx.make_data(model).replace(qpos=q)
    data = mjx.kinematics(model, data)
    data = mjx.com_pos(model, data)
    site_ids = np.concatenate([spec.sphere_site_ids, [spec.ee_site_id]])
    points = data.site_xpos[site_ids]
    bodies = jnp.asarray(spec.mj_model.site_bodyid[site_ids])
    jacp = jax.vmap(lambda p, b: mjx.jac(model, data, p, b)[0])(points, bodies)  # (P, n, 3)
    return points, jnp.swapaxes(jacp, -1, -2)


def forward_kinematics(arm: Arm, q: jax.Array) -> ArmKinematics:
    """``ArmKinematics`` at q (..., n) rad, in the world frame; any leading batch axes."""
    q = jnp.asarray(q)
    if q.shape[-1] != arm.n_joints:
        raise ValueError(f"q must have shape (..., {arm.n_joints}) for {arm.spec.name}, got {q.shape}")
    if not jnp.issubdtype(q.dtype, jnp.floating):
        q = q.astype(jnp.result_type(float))
    batch = q.shape[:-1]
    flat = q.reshape(-1, arm.n_joints)
    points, jacobians = jax.vmap(lambda c: _site_kinematics(arm, c))(flat)
    # MJX builds its Data in jax's default float type (float64 under x64) whatever q is.
    points, jacobians = points.astype(q.dtype), jacobians.astype(q.dtype)
    rotation = arm.base_rotation.astype(q.dtype)
    points = points @ rotation.T + arm.base_position.astype(q.dtype)
    jacobians = jnp.einsum("ij,bpjn->bpin", rotation, jacobians)
    points = points.reshape(batch + points.shape[1:])
    jacobians = jacobians.reshape(batch + jacobians.shape[1:])
    return ArmKinematics(
        ee_position=points[..., -1, :],
        ee_jacobian=jacobians[..., -1, :, :],
        sphere_positions=points[..., :-1, :],
        sphere_jacobians=jacobians[..., :-1, :, :],
    )


def ee_position(arm: Arm, q: jax.Array) -> jax.Array:
    """End-effector position (..., 3) m, world frame, at q (..., n)."""
    return forward_kinematics(arm, q).ee_position


def link_positions(arm: Arm, q) -> np.ndarray:
    """Body origins along the chain (..., L, 3) m, world frame, at q (..., n) (host, C MuJoCo).

    For figures: the polyline through them is the arm's skeleton.
    """
    import mujoco

    spec = arm.spec
    q = np.asarray(q, np.float64)
    flat = q.reshape(-1, spec.n_joints)
    data = mujoco.MjData(spec.mj_model)  # pyright: ignore[reportAttributeAccessIssue]  (mujoco's compiled bindings ship no stubs)
    out = np.empty((len(flat), len(spec.link_body_ids), 3))
    for i, config in enumerate(flat):
        data.qpos[:] = config
        mujoco.mj_kinematics(spec.mj_model, data)  # pyright: ignore[reportAttributeAccessIssue]  (mujoco's compiled bindings ship no stubs)
        out[i] = data.xpos[spec.link_body_ids]
    rotation, position = np.asarray(arm.base_rotation, np.float64), np.asarray(arm.base_position, np.float64)
    out = out @ rotation.T + position
    return out.reshape(q.shape[:-1] + out.shape[1:])


__all__ = ["ArmKinematics", "ee_position", "forward_kinematics", "link_positions"]
