"""Forward kinematics: end-effector and link-sphere positions and their Jacobians, by the
hinge-chain recursion (the default) or by MJX.

``forward_kinematics(arm, q)`` computes them the way ``arm.kinematics`` names (a static field of
the ``Arm``: ``load_arm(..., kinematics=...)``, ``arm.with_kinematics(...)``); its ``method``
argument overrides that for one call. Every caller in the package (the controller, the rollout,
``drive``, ``evaluate``) calls ``forward_kinematics(arm, q)``, so the arm's method is used
throughout, and being static it is part of the cache key of every compiled program that takes
the arm. Both methods give the site positions and Jacobians in the dtype of q:

* ``"chain"`` (the default): the quantities written out for trees of hinge and slide joints from
  the MjModel's arrays (body_parentid, body_pos, body_quat, jnt_pos, jnt_axis, qpos0, site_pos):
  per body R = R_parent C_body Rot(axis, q - qpos0) (Rodrigues, Rot = A0 + sin A1 + cos A2 with
  constant A_k; the products C_body A_k, and every constant factor, formed on the host), the joint anchors
  and axes on the way, and for a hinge the Jacobian column axis x (p - anchor) (slide: axis),
  zero for joints that are not the site body's ancestors. The base pose (R, t) is the model
  world frame's pose, so the anchors and axes, hence the Jacobians, are formed in the scene's
  world frame directly. Only elementwise ops (no dot, so no GEMM on a GPU), unrolled over the
  bodies with the tree and every zero of the constant vectors resolved on the host; mujoco.mjx
  is not imported. Against C MuJoCo (``mj_kinematics`` + ``mj_jacSite``, float64) it agrees
  to rounding (1e-15 on the shipped arms; tests/test_arm_kinematics_chain.py checks 1e-10). A
  model with ball or free joints, or mocap bodies, raises ``ChainKinematicsError``; for such a
  model ``load_arm`` without ``kinematics`` picks "mjx" (and warns once).
* ``"mjx"``: ``mjx.kinematics`` and ``mjx.com_pos`` once and ``mjx.jac`` at every site (the S
  collision spheres and the end effector). ``mjx.jac`` was chosen over ``jax.jacfwd`` of the
  positions by measurement on this 2-core CPU (batch 256, model closed over): planar3 1.1 vs
  3.9 us per configuration, Panda 4.5 vs 27.8 us, compile 3.2 vs 11.8 s. ``mjx.jac`` returns
  (nv, 3), the transpose of C MuJoCo's ``mj_jacSite`` (3, nv); the arrays here follow C
  MuJoCo, (3, n). Positions and Jacobians are moved to the world frame afterwards, p_w = R p_b
  + t and J_w = R J_b.

Why the chain is the default (experiments/arm_compile_anatomy.py; BENCHMARKS.md, "Arm
kinematics: chain vs MJX"): the same run time, results equal to rounding, at a fraction of the
first call. The Panda whole-arm rollout (16 link spheres and the end effector, the paper's SIREN,
float32) traces to 4181 jaxpr equations against 20 577 with MJX. On one NVIDIA H100 (jax
0.11.2, MuJoCo/MJX 4.2.0, 2026-12-25), B = 16 384, 100 steps: first call (trace + lower +
compile) 5.81 s against 10.12 s, 0.31 against 0.32 us per arm-step. On the 2-core AMD EPYC
CPU (jax 0.10.2), B = 256: first call 2.76 against 10.03 s, 58.8 against 64.9 us per
arm-step. Kinematics alone: 0.65 against 3.51 s first call on the H100, 1.1 against 5.2 us per
configuration on the CPU. Their float32 outputs are about as far apart as each is from the
float64 result (in the controller, the weighted solve amplifies the float32 rounding at
ill-conditioned configurations, alike for both).

The base pose (R, t) is made of traced arrays, so gradients reach the base pose and a new pose
reuses the compiled program. ``link_positions`` (host, C MuJoCo) gives the body origins along
the chain for figures.
"""

from __future__ import annotations

import dataclasses
import weakref

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vger_jax.arm.model import KINEMATICS_METHODS, Arm, ArmModelError, ArmSpec, check_kinematics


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


class ChainKinematicsError(ArmModelError):
    """A model that ``method="chain"`` cannot reproduce (ball or free joints, mocap bodies)."""


@dataclasses.dataclass(frozen=True)
class _Joint:
    hinge: bool  # else slide
    qpos_address: int
    dof_address: int
    position: np.ndarray  # (3,) anchor in the body frame
    axis: np.ndarray  # (3,) unit axis in the body frame
    qpos0: float
    rotation_terms: tuple[np.ndarray, np.ndarray, np.ndarray]  # Rot(axis, a) = A0 + sin(a) A1 + cos(a) A2


@dataclasses.dataclass(frozen=True)
class _ChainTables:
    """What ``method="chain"`` needs of an MjModel, float64, host."""

    nv: int
    parent: np.ndarray  # (nbody,) body_parentid
    position: np.ndarray  # (nbody, 3) body_pos
    rotation: np.ndarray  # (nbody, 3, 3) body_quat as matrices
    joints: tuple[tuple[_Joint, ...], ...]  # per body, in MuJoCo's order
    site_body: np.ndarray  # (nsite,)
    site_position: np.ndarray  # (nsite, 3)
    dof_ancestor: np.ndarray  # (nbody, nv) bool: the dof moves the body


def chain_tables(mj_model) -> _ChainTables:
    """The host tables of ``method="chain"`` for a C MuJoCo model; raises
    ``ChainKinematicsError`` listing what it cannot reproduce."""
    import mujoco

    m = mj_model
    joint_type = mujoco.mjtJoint  # pyright: ignore[reportAttributeAccessIssue]  (mujoco's compiled bindings ship no stubs)
    supported = (int(joint_type.mjJNT_HINGE), int(joint_type.mjJNT_SLIDE))
    problems = [
        f"joint {m.joint(j).name or j} is a {joint_type(int(m.jnt_type[j])).name.removeprefix('mjJNT_').lower()} joint"
        for j in range(m.njnt)
        if int(m.jnt_type[j]) not in supported
    ]
    if m.nmocap:
        problems.append(f"it has {m.nmocap} mocap bod{'y' if m.nmocap == 1 else 'ies'}")
    if problems:
        raise ChainKinematicsError(
            'the "chain" kinematics handle hinge and slide joints only (use kinematics="mjx", '
            'e.g. load_arm(..., kinematics="mjx") or arm.with_kinematics("mjx")): ' + "; ".join(problems)
        )
    nbody, nv = int(m.nbody), int(m.nv)
    rotation = np.empty((nbody, 3, 3))
    for b in range(nbody):
        mat = np.empty(9)
        mujoco.mju_quat2Mat(mat, np.asarray(m.body_quat[b], np.float64))  # pyright: ignore[reportAttributeAccessIssue]  (mujoco's compiled bindings ship no stubs)
        rotation[b] = mat.reshape(3, 3)
    joints: list[list[_Joint]] = [[] for _ in range(nbody)]
    for j in range(m.njnt):
        axis = np.asarray(m.jnt_axis[j], np.float64)
        cross = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
        outer = np.outer(axis, axis)
        qadr = int(m.jnt_qposadr[j])
        joints[int(m.jnt_bodyid[j])].append(
            _Joint(
                hinge=int(m.jnt_type[j]) == int(joint_type.mjJNT_HINGE),
                qpos_address=qadr,
                dof_address=int(m.jnt_dofadr[j]),
                position=np.asarray(m.jnt_pos[j], np.float64),
                axis=axis,
                qpos0=float(m.qpos0[qadr]),
                # Rodrigues for a unit axis: I + sin K + (1 - cos) K^2, K^2 = a a^T - I.
                rotation_terms=(outer, cross, np.eye(3) - outer),
            )
        )
    parent = np.asarray(m.body_parentid, np.int64)
    ancestor = np.zeros((nbody, nv), bool)
    for b in range(1, nbody):  # MuJoCo numbers parents before their children
        ancestor[b] = ancestor[parent[b]]
        for joint in joints[b]:
            ancestor[b, joint.dof_address] = True
    return _ChainTables(
        nv=nv,
        parent=parent,
        position=np.asarray(m.body_pos, np.float64),
        rotation=rotation,
        joints=tuple(tuple(j) for j in joints),
        site_body=np.asarray(m.site_bodyid, np.int64),
        site_position=np.asarray(m.site_pos, np.float64),
        dof_ancestor=ancestor,
    )


_CHAIN_TABLES: weakref.WeakKeyDictionary[ArmSpec, _ChainTables] = weakref.WeakKeyDictionary()


def _spec_chain_tables(spec: ArmSpec) -> _ChainTables:
    if spec not in _CHAIN_TABLES:
        _CHAIN_TABLES[spec] = chain_tables(spec.mj_model)
    return _CHAIN_TABLES[spec]


class _Frame:
    """A body frame's world rotation as ``left @ right`` (``left`` traced or a NumPy constant,
    ``right`` a NumPy constant) and its origin ``origin`` (traced or constant), so that the
    constant factors of the chain multiply on the host and a traced vector is formed only where
    a joint has moved something."""

    def __init__(self, left, right: np.ndarray, origin):
        self.left, self.right, self.origin = left, right, origin

    def rotate(self, v: np.ndarray, dtype):
        """R v for a constant vector v (3,): the columns of ``left`` that v's nonzero entries pick."""
        w = self.right @ v
        if isinstance(self.left, np.ndarray):
            return self.left @ w
        terms = [
            self.left[:, k] if w[k] == 1.0 else self.left[:, k] * jnp.asarray(w[k], dtype)
            for k in range(3)
            if w[k] != 0.0
        ]
        return sum(terms[1:], terms[0]) if terms else np.zeros(3)

    def point(self, v: np.ndarray, dtype):
        """origin + R v."""
        offset = self.rotate(v, dtype)
        if isinstance(self.origin, np.ndarray) and isinstance(offset, np.ndarray):
            return self.origin + offset
        return jnp.asarray(self.origin, dtype) + offset

    def hinge(self, joint: _Joint, angle, dtype) -> _Frame:
        """The frame turned by ``angle`` about the joint's axis through its anchor."""
        a0, a1, a2 = (self.right @ a for a in joint.rotation_terms)
        s, c = jnp.sin(angle), jnp.cos(angle)
        if isinstance(self.left, np.ndarray):
            a0, a1, a2 = (self.left @ a for a in (a0, a1, a2))
            left = jnp.asarray(a0, dtype) + s * jnp.asarray(a1, dtype) + c * jnp.asarray(a2, dtype)
        else:
            turn = jnp.asarray(a0, dtype) + s * jnp.asarray(a1, dtype) + c * jnp.asarray(a2, dtype)
            left = jnp.sum(self.left[:, :, None] * turn[None, :, :], axis=1)
        turned = _Frame(left, np.eye(3), self.origin)
        if np.any(joint.position != 0.0):  # off-centre rotation: the anchor stays where it is
            anchor = self.point(joint.position, dtype)
            turned.origin = anchor - turned.rotate(joint.position, dtype)
        return turned


def _chain_site_kinematics(
    tables: _ChainTables, site_ids: np.ndarray, q: jax.Array, base_rotation=None, base_position=None
) -> tuple[jax.Array, jax.Array]:
    """``_site_kinematics`` for one configuration q (nq,) by the chain recursion, in q's dtype:
    positions (P, 3) and Jacobians (P, 3, nv) of the sites ``site_ids``. With ``base_rotation``
    (3, 3) and ``base_position`` (3,) (the arm's base pose, traced) the model's world frame is
    placed there, so both come out in the scene's world frame directly (axes and anchors are
    formed in it: no transform of the Jacobians afterwards); without, in the model's frame."""
    dtype = q.dtype
    coordinates = [q[i] for i in range(q.shape[-1])]
    if base_rotation is None:
        frames: list[_Frame] = [_Frame(np.eye(3), np.eye(3), np.zeros(3))]
    else:
        frames = [_Frame(jnp.asarray(base_rotation, dtype), np.eye(3), jnp.asarray(base_position, dtype))]
    axes: list = [np.zeros(3)] * tables.nv
    anchors: list = [np.zeros(3)] * tables.nv
    hinge = np.zeros(tables.nv, bool)
    for b in range(1, len(tables.parent)):
        parent = frames[int(tables.parent[b])]
        frame = _Frame(parent.left, parent.right @ tables.rotation[b], parent.point(tables.position[b], dtype))
        for joint in tables.joints[b]:
            axes[joint.dof_address] = frame.rotate(joint.axis, dtype)
            anchors[joint.dof_address] = frame.point(joint.position, dtype)
            hinge[joint.dof_address] = joint.hinge
            displacement = coordinates[joint.qpos_address]
            if joint.qpos0 != 0.0:  # a reference position (MJCF ref)
                displacement = displacement - jnp.asarray(joint.qpos0, dtype)
            if joint.hinge:
                frame = frame.hinge(joint, displacement, dtype)
            else:
                frame = _Frame(frame.left, frame.right, frame.origin + axes[joint.dof_address] * displacement)
        frames.append(frame)
    as_array = lambda v: jnp.asarray(v, dtype)
    points = jnp.stack(
        [as_array(frames[int(tables.site_body[s])].point(tables.site_position[s], dtype)) for s in site_ids]
    )  # (P, 3)
    axis = jnp.stack([as_array(a) for a in axes])  # (nv, 3)
    anchor = jnp.stack([as_array(a) for a in anchors])
    columns = jnp.where(
        jnp.asarray(hinge)[None, :, None], jnp.cross(axis[None], points[:, None] - anchor[None]), axis[None]
    )  # (P, nv, 3)
    mask = tables.dof_ancestor[tables.site_body[site_ids]]  # (P, nv)
    columns = jnp.where(jnp.asarray(mask)[:, :, None], columns, jnp.zeros((), dtype))
    return points, jnp.swapaxes(columns, -1, -2)


def forward_kinematics(arm: Arm, q: jax.Array, *, method: str | None = None) -> ArmKinematics:
    """``ArmKinematics`` at q (..., n) rad, in the world frame; any leading batch axes.

    method: "chain" or "mjx" (module docstring); None (the default): ``arm.kinematics``, as
    every caller in the package leaves it. Raises ArmModelError for another name (listing the
    valid ones), ``ChainKinematicsError`` for "chain" on a model it cannot reproduce.
    """
    method = check_kinematics(arm.kinematics if method is None else method)
    q = jnp.asarray(q)
    if q.shape[-1] != arm.n_joints:
        raise ValueError(f"q must have shape (..., {arm.n_joints}) for {arm.spec.name}, got {q.shape}")
    if not jnp.issubdtype(q.dtype, jnp.floating):
        q = q.astype(jnp.result_type(float))
    batch = q.shape[:-1]
    flat = q.reshape(-1, arm.n_joints)
    if method == "chain":  # in the world frame directly
        tables = _spec_chain_tables(arm.spec)
        site_ids = np.concatenate([arm.spec.sphere_site_ids, [arm.spec.ee_site_id]])
        rotation, position = arm.base_rotation.astype(q.dtype), arm.base_position.astype(q.dtype)
        points, jacobians = jax.vmap(lambda c: _chain_site_kinematics(tables, site_ids, c, rotation, position))(flat)
    else:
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


__all__ = [
    "KINEMATICS_METHODS",
    "ArmKinematics",
    "ChainKinematicsError",
    "chain_tables",
    "ee_position",
    "forward_kinematics",
    "link_positions",
]
