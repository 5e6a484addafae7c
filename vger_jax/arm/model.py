"""Arm models: the ones shipped with the package, a user's own MJCF file, and the ``Arm`` value
the controller works on.

The MJCF files in ``models/`` are written for this package (PyPI's menagerie and
robot_descriptions download robots at run time and do not work offline): ``panda`` is a
7-DoF Franka Emika Panda from its published (modified) DH table and joint limits, ``ur5e`` a
6-DoF Universal Robots UR5e from its published standard DH table, ``planar3`` a 3-link
planar arm for fast tests. Links are primitive capsules (meshes make MJX compile slowly).
``load_arm`` takes a shipped name or the path of any MJCF file that follows the conventions
below (docs/ROBOTS.md explains them, with the UR5e as the worked example); a file that
breaks them raises one ``ArmModelError`` that names the file and lists every problem:

* hinge joints only (nq = nv = n), each with a position range (lower < upper);
* a site named ``ee`` (the end effector) and sites named ``sphere_*`` (the collision spheres
  whose clearance the controller keeps and the metrics report; type sphere, size = radius > 0);
* a custom numeric ``velocity_limit`` with one joint speed limit > 0 per joint, rad/s;
* optional: a keyframe ``home`` within the limits (the default start configuration; without
  one, q = 0 clipped into the limits);
* optional, for the MJX dynamics rollout only: actuators, n position servos on the joints in
  order, then n velocity servos in the same order.

``Arm`` is a pytree: its base pose (where the arm stands in the scene, world frame = the
distance field's frame), joint limits and sphere radii are arrays, so ``jax.grad`` reaches
the base pose; the MuJoCo model sits in a static ``ArmSpec`` that compares by identity.
``load_arm`` caches one spec per model (per file and modification time for a path), so arms
built by separate calls share the compiled programs.

``Arm.kinematics`` (static, like the spec) names how ``forward_kinematics`` computes the
link-sphere and end-effector positions and Jacobians everywhere the arm is used (controller,
rollout, drive, evaluation): ``"chain"`` (the default, a hinge-chain recursion written from
the MjModel's arrays) or ``"mjx"`` (MJX's kinematics, com_pos and jac); see
``vger_jax.arm.kinematics`` for the two and why the chain is the default. ``load_arm(...,
kinematics=...)`` sets it, ``arm.with_kinematics(...)`` switches it; being static, it is part
of every compiled program's cache key, so the two never share (or mix up) a compiled program.
"""

from __future__ import annotations

import functools
import os
import warnings
import weakref
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vger_jax._env import configure_xla_flags

MODELS_DIR = Path(__file__).resolve().parent / "models"
MODELS = {
    "panda": "panda.xml",  # Franka Emika Panda, 7 DoF, DH kinematics, 16 link spheres
    "planar3": "planar3.xml",  # planar 3-link arm (0.40, 0.30, 0.20 m), 6 link spheres
    "ur5e": "ur5e.xml",  # Universal Robots UR5e, 6 DoF, standard DH kinematics, 13 link spheres
}
CONVENTIONS_DOC = "docs/ROBOTS.md"  # where the conventions of a model file are explained
EE_SITE = "ee"
SPHERE_PREFIX = "sphere_"
VELOCITY_LIMIT = "velocity_limit"
HOME_KEY = "home"
WORKSPACE_SAMPLES = 8192  # random configurations behind the reach estimate
# How forward_kinematics computes the sites' positions and Jacobians (Arm.kinematics; the
# first is the default, vger_jax.arm.kinematics says why).
KINEMATICS_METHODS = ("chain", "mjx")
DEFAULT_KINEMATICS = KINEMATICS_METHODS[0]


def import_mjx():
    """``mujoco.mjx``, imported with its stdout silenced: without the optional ``warp``
    package, mjx prints "Failed to import warp" lines on import, which are noise here (the
    project uses MJX's JAX backend only)."""
    import contextlib
    import io
    import sys

    configure_xla_flags(arm=True)  # MJX on the CPU needs it; in time if jax has not computed yet
    if "mujoco.mjx" not in sys.modules:
        with contextlib.redirect_stdout(io.StringIO()):
            from mujoco import mjx  # noqa: F401
    from mujoco import mjx

    return mjx


class ArmModelError(ValueError):
    """An unknown model name, a model file that breaks the conventions, or a bad base pose."""


class JointLimitError(ValueError):
    """A start configuration outside the joint position limits (or of the wrong shape)."""


def check_kinematics(method) -> str:
    """``method`` if it names a kinematics method (``KINEMATICS_METHODS``); else ArmModelError
    naming the valid ones."""
    if not isinstance(method, str) or method not in KINEMATICS_METHODS:
        raise ArmModelError(
            f"kinematics must be one of {', '.join(repr(m) for m in KINEMATICS_METHODS)}, got {method!r}"
        )
    return method


def _convention_problems(m) -> list[str]:
    """Every way the MuJoCo model ``m`` breaks the conventions ``ArmSpec`` relies on, one
    sentence each (empty: it follows them)."""
    import mujoco

    problems = []
    n = int(m.njnt)
    names = [m.joint(i).name or f"joint {i}" for i in range(n)]
    if n == 0:
        problems.append("it has no joints (vger_jax arms are chains of hinge joints)")
    joint_type = mujoco.mjtJoint  # pyright: ignore[reportAttributeAccessIssue]  (mujoco's compiled bindings ship no stubs)
    not_hinge = [
        f"{names[i]} ({joint_type(int(m.jnt_type[i])).name.removeprefix('mjJNT_').lower()})"
        for i in range(n)
        if m.jnt_type[i] != joint_type.mjJNT_HINGE
    ]
    if not_hinge:
        problems.append(f"joints must all be hinges; these are not: {', '.join(not_hinge)}")
    unlimited = [names[i] for i in range(n) if not m.jnt_limited[i]]
    if unlimited:
        problems.append(
            f'every joint needs a position range (range="lower upper", rad); these have none: {", ".join(unlimited)}'
        )
    empty = [
        f"{names[i]} [{m.jnt_range[i, 0]:g}, {m.jnt_range[i, 1]:g}]"
        for i in range(n)
        if m.jnt_limited[i] and not m.jnt_range[i, 0] < m.jnt_range[i, 1]
    ]
    if empty:
        problems.append(f"joint ranges need lower < upper: {', '.join(empty)}")
    sites = [m.site(i).name for i in range(m.nsite)]
    if EE_SITE not in sites:
        problems.append(
            f'no site named {EE_SITE!r} (the end effector, e.g. <site name="{EE_SITE}" pos="0 0 0.1"/> '
            "in the last link)"
        )
    spheres = [i for i, s in enumerate(sites) if s.startswith(SPHERE_PREFIX)]
    if not spheres:
        problems.append(f"no collision spheres: sites named {SPHERE_PREFIX}* (type sphere, size = radius in m)")
    wrong_type = [sites[i] for i in spheres if m.site_type[i] != mujoco.mjtGeom.mjGEOM_SPHERE]  # pyright: ignore[reportAttributeAccessIssue]  (mujoco's compiled bindings ship no stubs)
    if wrong_type:
        problems.append(f'collision-sphere sites must have type="sphere": {", ".join(wrong_type)}')
    no_radius = [sites[i] for i in spheres if not m.site_size[i, 0] > 0]
    if no_radius:
        problems.append(f"collision-sphere sites need a radius size > 0: {', '.join(no_radius)}")
    try:
        velocity = np.asarray(m.numeric(VELOCITY_LIMIT).data, np.float64)
    except KeyError:
        problems.append(
            f"no joint speed limits: a custom numeric {VELOCITY_LIMIT!r} with one value > 0 (rad/s) per "
            f'joint, <custom><numeric name="{VELOCITY_LIMIT}" data="..."/></custom>'
        )
    else:
        if velocity.shape != (n,) or not np.all(velocity > 0):
            problems.append(f"{VELOCITY_LIMIT} needs {n} values > 0 (one per joint), got {velocity.tolist()}")
    try:
        home = np.asarray(m.key(HOME_KEY).qpos, np.float64)
    except KeyError:
        home = None
    if home is not None and m.nq == n:
        outside = [
            f"{names[i]} = {home[i]:g} not in [{m.jnt_range[i, 0]:g}, {m.jnt_range[i, 1]:g}]"
            for i in range(n)
            if m.jnt_limited[i] and not m.jnt_range[i, 0] <= home[i] <= m.jnt_range[i, 1]
        ]
        if outside:
            problems.append(f"keyframe {HOME_KEY!r} is outside the joint limits: {'; '.join(outside)}")
    if m.nu:
        problems += _servo_problems(m, names)
    return problems


def _servo_problems(m, names: list[str]) -> list[str]:
    """The actuator layout the dynamics rollout drives (ctrl = [q_ref (n), qdot_ref (n)]):
    n position servos on joints 0..n-1 in order, then n velocity servos in the same order."""
    import mujoco

    n = int(m.njnt)
    layout = f"the actuators must be {n} position servos (one per joint, in joint order) then {n} velocity servos"
    if m.nu != 2 * n:
        return [f"{layout}; found {m.nu} actuator(s) (or remove them all: they are only needed for dynamics=True)"]
    wrong = []
    for a in range(m.nu):
        joint = a % n
        kind = "position" if a < n else "velocity"
        on_joint = m.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT and int(m.actuator_trnid[a, 0]) == joint  # pyright: ignore[reportAttributeAccessIssue]  (mujoco's compiled bindings ship no stubs)
        # MuJoCo's shortcuts: position = bias -kp q (biasprm[1] < 0); velocity = bias -kv qdot only.
        bias = m.actuator_biasprm[a]
        right_kind = bias[1] < 0 if kind == "position" else (bias[1] == 0 and bias[2] < 0)
        if not (on_joint and right_kind):
            wrong.append(f"actuator {a} ({m.actuator(a).name or 'unnamed'}) should be a {kind} servo on {names[joint]}")
    return [f"{layout}: " + "; ".join(wrong)] if wrong else []


class ArmSpec:
    """The static part of an arm: MuJoCo model, site indices and names. Compares by identity.

    Attributes: name (the shipped name, or the file's stem); path (the MJCF file); mj_model
    (C MuJoCo, never modified); n_joints; joint_names; sphere_names (S,); sphere_site_ids
    (S,) int; ee_site_id; sphere_radius (S,) m; q_lower, q_upper (n,) rad; velocity_limit
    (n,) rad/s; home (n,) rad; has_servos (the actuators the dynamics rollout needs);
    model_id (what ``load_arm`` takes to rebuild it: the shipped name or the absolute path);
    link_body_ids: the bodies that move, and the base (for drawing).

    Raises ArmModelError naming the file and listing every convention it breaks (see the
    module docstring and docs/ROBOTS.md).
    """

    def __init__(self, name: str, path: Path):
        import mujoco

        self.name = name
        self.path = Path(path)
        try:
            m = mujoco.MjModel.from_xml_path(str(path))  # pyright: ignore[reportAttributeAccessIssue]  (mujoco's compiled bindings ship no stubs)
        except ValueError as err:  # mujoco's parse and compile errors
            raise ArmModelError(f"{path}: MuJoCo cannot load it: {err}") from err
        self.mj_model = m
        problems = _convention_problems(m)
        if problems:
            listed = "\n".join(f"  - {p}" for p in problems)
            raise ArmModelError(
                f"{path} does not follow the vger_jax arm conventions ({len(problems)} problem"
                f"{'s' if len(problems) > 1 else ''}; see {CONVENTIONS_DOC}):\n{listed}"
            )
        self.n_joints = int(m.nq)
        self.joint_names = tuple(m.joint(i).name or f"joint {i}" for i in range(m.njnt))
        sites = [(i, m.site(i).name) for i in range(m.nsite)]
        self.sphere_site_ids = np.array([i for i, s in sites if s.startswith(SPHERE_PREFIX)], np.int32)
        self.sphere_names = tuple(s for _, s in sites if s.startswith(SPHERE_PREFIX))
        self.ee_site_id = int(m.site(EE_SITE).id)
        self.sphere_radius = np.asarray(m.site_size[self.sphere_site_ids, 0], np.float64)
        self.q_lower = np.asarray(m.jnt_range[:, 0], np.float64)
        self.q_upper = np.asarray(m.jnt_range[:, 1], np.float64)
        self.velocity_limit = np.asarray(m.numeric(VELOCITY_LIMIT).data, np.float64)
        try:
            self.home = np.asarray(m.key(HOME_KEY).qpos, np.float64)
        except KeyError:
            self.home = np.clip(np.zeros(self.n_joints), self.q_lower, self.q_upper)
        self.has_servos = m.nu == 2 * self.n_joints
        # What load_arm takes to rebuild this spec: the shipped name, or the file's absolute path.
        self.model_id = name if name in MODELS and self.path == MODELS_DIR / MODELS[name] else str(self.path)
        # Bodies along the chain (world excluded), drawn as the arm's skeleton.
        self.link_body_ids = np.arange(1, m.nbody, dtype=np.int32)
        self._mjx_models: dict = {}
        self._workspace: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def n_spheres(self) -> int:
        return len(self.sphere_site_ids)

    def mjx_model(self, dtype) -> Any:  # an mjx.Model (mjx is imported lazily)
        """The ``mjx.Model`` with float arrays of ``dtype`` (float32, or float64 under x64).

        Called at trace time: the model enters the compiled program as constants, which on
        this CPU made the batched kinematics ~30% faster than passing it as an argument.
        """
        key = jnp.dtype(dtype).name
        if key not in self._mjx_models:
            mjx = import_mjx()

            # Concrete arrays even when first asked for inside a trace (a cached tracer
            # would leak into the next program).
            with jax.ensure_compile_time_eval(), jax.enable_x64(key == "float64"):
                self._mjx_models[key] = mjx.put_model(self.mj_model)
        return self._mjx_models[key]

    def workspace(self) -> tuple[np.ndarray, np.ndarray]:
        """(configurations (W, n) rad, end-effector positions (W, 3) m, base frame) for
        W = WORKSPACE_SAMPLES configurations uniform within the limits (C MuJoCo, once)."""
        if self._workspace is None:
            import mujoco

            m = self.mj_model
            d = mujoco.MjData(m)  # pyright: ignore[reportAttributeAccessIssue]  (mujoco's compiled bindings ship no stubs)
            rng = np.random.default_rng(0)
            qs = rng.uniform(self.q_lower, self.q_upper, (WORKSPACE_SAMPLES, self.n_joints))
            out = np.empty((WORKSPACE_SAMPLES, 3))
            for i, q in enumerate(qs):
                d.qpos[:] = q
                mujoco.mj_kinematics(m, d)  # pyright: ignore[reportAttributeAccessIssue]  (mujoco's compiled bindings ship no stubs)
                out[i] = d.site_xpos[self.ee_site_id]
            self._workspace = (qs, out)
        return self._workspace

    def __repr__(self) -> str:
        return f"ArmSpec({self.name!r}, {self.n_joints} joints, {self.n_spheres} spheres)"


def arm_spec(model: str | os.PathLike) -> ArmSpec:
    """The (cached) ``ArmSpec`` of a shipped model name (see ``MODELS``) or of an MJCF file.

    A string that names no shipped model is read as a path when it looks like one (it ends
    in .xml or holds a path separator) or names an existing file. Raises ArmModelError for an
    unknown name (listing the valid ones), a missing file, or a file that breaks the
    conventions (listing every problem). A file is read again when it has changed on disk.
    """
    if isinstance(model, str) and model in MODELS:
        return _shipped_spec(model)
    text = os.fspath(model)
    path = Path(text).expanduser()
    looks_like_path = not isinstance(model, str) or text.endswith(".xml") or os.sep in text or "/" in text
    if not path.is_file():
        if looks_like_path:
            what = "is a folder, not an MJCF file" if path.is_dir() else "does not exist"
            raise ArmModelError(f"arm model file {path} {what}")
        raise ArmModelError(
            f"unknown arm model {text!r}; valid models: {', '.join(sorted(MODELS))}, "
            f"or the path of an MJCF file that follows {CONVENTIONS_DOC}"
        )
    path = path.resolve()
    shipped = {(MODELS_DIR / file).resolve(): name for name, file in MODELS.items()}
    if path in shipped:  # a shipped model by its path: the same spec, the same compiled programs
        return _shipped_spec(shipped[path])
    return _file_spec(str(path), path.stat().st_mtime_ns)


@functools.cache
def _shipped_spec(name: str) -> ArmSpec:
    return ArmSpec(name, MODELS_DIR / MODELS[name])


@functools.lru_cache(maxsize=32)
def _file_spec(path: str, mtime_ns: int) -> ArmSpec:
    return ArmSpec(Path(path).stem, Path(path))


@struct.dataclass
class Arm:
    """An arm placed in the scene. Leaves are arrays (traced); ``spec`` and ``kinematics``
    are static.

    base_position: (3,) m, the base frame's origin in the world (the field's frame);
    base_rotation: (3, 3), base frame -> world rotation;
    q_lower, q_upper: (n,) rad joint position limits; velocity_limit: (n,) rad/s;
    sphere_radius: (S,) m, the collision spheres' radii;
    kinematics: "chain" or "mjx", how ``forward_kinematics`` computes the sites' positions
    and Jacobians (module docstring; ``with_kinematics`` switches it).
    """

    base_position: jax.Array
    base_rotation: jax.Array
    q_lower: jax.Array
    q_upper: jax.Array
    velocity_limit: jax.Array
    sphere_radius: jax.Array
    spec: ArmSpec = struct.field(pytree_node=False)
    kinematics: str = struct.field(pytree_node=False, default=DEFAULT_KINEMATICS)

    def __post_init__(self):
        check_kinematics(self.kinematics)

    @property
    def n_joints(self) -> int:
        return self.spec.n_joints

    @property
    def n_spheres(self) -> int:
        return self.spec.n_spheres

    @property
    def home(self) -> np.ndarray:
        """(n,) rad, the model's ``home`` keyframe."""
        return self.spec.home

    def with_base(self, position, quat=None) -> Arm:
        """The same arm at another base pose: position (3,) m, quat (4,) (w, x, y, z)."""
        rotation = self.base_rotation if quat is None else quat_to_matrix(quat, self.base_rotation.dtype)
        return self.replace(base_position=jnp.asarray(position, self.base_position.dtype), base_rotation=rotation)  # pyright: ignore[reportAttributeAccessIssue]  (flax.struct.dataclass adds replace at runtime)

    def with_kinematics(self, method: str) -> Arm:
        """The same arm with ``forward_kinematics`` computed by ``method``, "chain" or "mjx"
        (module docstring). Raises ArmModelError for another name, ChainKinematicsError
        (an ArmModelError) for "chain" on a model the chain cannot reproduce. A new method means
        new compiled programs (the field is static): switch before the first call."""
        check_kinematics(method)
        if method == "chain":
            _require_chain(self.spec)
        return self.replace(kinematics=method)  # pyright: ignore[reportAttributeAccessIssue]  (flax.struct.dataclass adds replace at runtime)

    def to_world(self, points: jax.Array) -> jax.Array:
        """Base-frame points (..., 3) -> world (..., 3)."""
        return points @ self.base_rotation.T + self.base_position


def _require_chain(spec: ArmSpec) -> None:
    """Raises ChainKinematicsError when the chain recursion cannot reproduce ``spec``'s model
    (its host tables are built once per spec and kept for the traces)."""
    from vger_jax.arm.kinematics import _spec_chain_tables

    _spec_chain_tables(spec)


_FELL_BACK: weakref.WeakSet[ArmSpec] = weakref.WeakSet()  # specs whose fallback to "mjx" was warned about


def _default_kinematics(spec: ArmSpec) -> str:
    """The default kinematics of ``spec``: "chain" where the chain recursion reproduces its
    model, else "mjx" (with one warning per spec, naming what the chain cannot do)."""
    from vger_jax.arm.kinematics import ChainKinematicsError

    try:
        _require_chain(spec)
    except ChainKinematicsError as err:
        if spec not in _FELL_BACK:
            _FELL_BACK.add(spec)
            warnings.warn(
                f'{spec.path}: arm kinematics "mjx" instead of the default "chain" ({err})',
                RuntimeWarning,
                stacklevel=3,
            )
        return "mjx"
    return "chain"


def quat_to_matrix(quat, dtype=None) -> jax.Array:
    """Unit quaternion (w, x, y, z) (4,) -> rotation matrix (3, 3); normalises first."""
    q = jnp.asarray(quat, dtype or jnp.result_type(float))
    w, x, y, z = q / jnp.sqrt(jnp.sum(q * q))
    return jnp.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def yaw_quat(yaw: float) -> np.ndarray:
    """(w, x, y, z) of a rotation by ``yaw`` rad about the world z axis."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def load_arm(
    name: str | os.PathLike = "panda",
    base_position=(0.0, 0.0, 0.0),
    base_quat=(1.0, 0.0, 0.0, 0.0),
    dtype=None,
    *,
    kinematics: str | None = None,
) -> Arm:
    """The arm ``name`` with its base at ``base_position`` (3,) m, oriented by ``base_quat``
    (4,) (w, x, y, z). name: a shipped model (see ``MODELS``) or the path of your own MJCF
    file that follows the conventions of docs/ROBOTS.md. dtype: float type of the leaves
    (default: jax's default float, float64 under x64).

    kinematics: how ``forward_kinematics`` computes the sites' positions and Jacobians, kept on
    the arm (``Arm.kinematics``, static): "chain" (the hinge-chain recursion: the Panda
    rollout's first call 5.8 s against MJX's 10.1 s on an H100, 2.8 against 10.0 s on a 2-core
    CPU, the same run time, results equal to rounding; vger_jax.arm.kinematics) or "mjx" (MJX's kinematics,
    com_pos and jac). None (the default): "chain", or "mjx" with a RuntimeWarning (once per
    model) for a model the chain cannot reproduce (mocap bodies, ball or free joints);
    "chain" asked for explicitly raises ``ChainKinematicsError`` (an ArmModelError) for such
    a model instead. ``arm.with_kinematics(...)`` switches it later.

    Raises ArmModelError for an unknown name (the message lists the valid ones), a model file
    that breaks the conventions (the message names the file and lists every problem), a
    non-finite / zero base pose, or an unknown ``kinematics`` (the message lists the valid ones).
    """
    configure_xla_flags(arm=True)  # before this function's first jax computation (vger_jax._env)
    if kinematics is not None:
        check_kinematics(kinematics)
    spec = arm_spec(name)
    dtype = dtype or jnp.result_type(float)
    position = np.asarray(base_position, np.float64)
    quat = np.asarray(base_quat, np.float64)
    if position.shape != (3,) or not np.all(np.isfinite(position)):
        raise ArmModelError(f"base_position must be 3 finite numbers, got {position.tolist()}")
    if quat.shape != (4,) or not np.all(np.isfinite(quat)) or np.linalg.norm(quat) < 1e-9:
        raise ArmModelError(f"base_quat must be 4 finite numbers (w, x, y, z), not all zero, got {quat.tolist()}")
    if kinematics is None:
        kinematics = _default_kinematics(spec)
    elif kinematics == "chain":
        _require_chain(spec)
    as_array = lambda v: jnp.asarray(v, dtype)
    return Arm(
        base_position=as_array(position),
        base_rotation=quat_to_matrix(quat, dtype),
        q_lower=as_array(spec.q_lower),
        q_upper=as_array(spec.q_upper),
        velocity_limit=as_array(spec.velocity_limit),
        sphere_radius=as_array(spec.sphere_radius),
        spec=spec,
        kinematics=kinematics,
    )


def check_configuration(arm: Arm, q, *, name: str = "q0") -> np.ndarray:
    """``q`` as a float64 array (n,) or (B, n), checked on the host: right width, finite and
    within the joint limits. Raises JointLimitError naming the joints and their limits."""
    q = np.asarray(q, np.float64)
    n = arm.n_joints
    if q.ndim not in (1, 2) or q.shape[-1] != n or (q.ndim == 2 and q.shape[0] == 0):
        raise JointLimitError(f"{name} must have shape ({n},) or (B, {n}) for {arm.spec.name}, got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise JointLimitError(f"{name} must be finite")
    lo, hi = np.asarray(arm.q_lower, np.float64), np.asarray(arm.q_upper, np.float64)
    bad = np.argwhere((q < lo) | (q > hi))
    if len(bad):
        rows = []
        for index in bad[:6]:
            j = int(index[-1])
            value = q[tuple(index)]
            where = f"[{int(index[0])}]" if q.ndim == 2 else ""
            rows.append(f"{arm.spec.joint_names[j]}{where} = {value:.4f} not in [{lo[j]:.4f}, {hi[j]:.4f}]")
        more = f" (and {len(bad) - 6} more)" if len(bad) > 6 else ""
        raise JointLimitError(f"{name} is outside the joint limits of {arm.spec.name}: " + "; ".join(rows) + more)
    return q


def closest_reachable(arm: Arm, goal, *, seeds: int = 8) -> tuple[np.ndarray, float]:
    """(point (3,), distance) of the end-effector position nearest to ``goal`` (3,), world
    frame, m, found on the host with C MuJoCo: from the ``seeds`` sampled workspace
    configurations nearest to the goal, bounded L-BFGS-B on |x_ee(q) - goal|^2 within the
    joint limits (gradient 2 J^T (x_ee - goal) from ``mj_jacSite``). A local search, so an
    upper bound of the true distance; well above the goal tolerance, the goal is out of reach.
    """
    import mujoco
    from scipy.optimize import minimize

    goal = np.asarray(goal, np.float64)
    spec = arm.spec
    rotation, position = np.asarray(arm.base_rotation, np.float64), np.asarray(arm.base_position, np.float64)
    goal_base = rotation.T @ (goal - position)
    samples_q, samples_x = spec.workspace()
    starts = samples_q[np.argsort(np.linalg.norm(samples_x - goal_base, axis=-1))[:seeds]]
    m = spec.mj_model
    d = mujoco.MjData(m)  # pyright: ignore[reportAttributeAccessIssue]  (mujoco's compiled bindings ship no stubs)
    jac = np.zeros((3, spec.n_joints))

    def objective(q):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)  # pyright: ignore[reportAttributeAccessIssue]  (mujoco's compiled bindings ship no stubs)
        mujoco.mj_comPos(m, d)  # pyright: ignore[reportAttributeAccessIssue]  (mujoco's compiled bindings ship no stubs)
        mujoco.mj_jacSite(m, d, jac, None, spec.ee_site_id)  # pyright: ignore[reportAttributeAccessIssue]  (mujoco's compiled bindings ship no stubs)
        error = d.site_xpos[spec.ee_site_id] - goal_base
        return float(error @ error), 2.0 * jac.T @ error

    bounds = list(zip(spec.q_lower, spec.q_upper))
    best = min(
        (minimize(objective, q, jac=True, method="L-BFGS-B", bounds=bounds, options={"maxiter": 200}) for q in starts),
        key=lambda r: r.fun,
    )
    d.qpos[:] = best.x
    mujoco.mj_kinematics(m, d)  # pyright: ignore[reportAttributeAccessIssue]  (mujoco's compiled bindings ship no stubs)
    point = d.site_xpos[spec.ee_site_id].copy()
    return rotation @ point + position, float(np.linalg.norm(point - goal_base))


__all__ = [
    "CONVENTIONS_DOC",
    "DEFAULT_KINEMATICS",
    "KINEMATICS_METHODS",
    "MODELS",
    "Arm",
    "ArmModelError",
    "ArmSpec",
    "JointLimitError",
    "arm_spec",
    "check_configuration",
    "check_kinematics",
    "closest_reachable",
    "load_arm",
    "quat_to_matrix",
    "yaw_quat",
]
