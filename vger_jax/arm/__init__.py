"""The task-space policy on a robot arm (paper §3.3, "pull the DS into configuration space").

``load_arm(name)`` gives a shipped MJCF model placed in the scene; ``forward_kinematics``
its end-effector and link-sphere positions and Jacobians (MJX); ``make_controller(policy,
ArmConfig())`` the damped least-squares controller with joint-limit avoidance and, beyond the
paper, whole-arm avoidance; ``arm_rollout`` batched, differentiable joint-space rollouts
(kinematic, or MJX dynamics with servos); ``arm.metrics`` the path, clearance and limit
metrics; ``compare_avoidance`` / ``place_base`` whole-arm vs end-effector-only control on
exact geometry; ``arm_command`` the body of ``vger arm``.
"""

from vger_jax._env import configure_xla_flags as _configure_xla_flags

_configure_xla_flags(arm=True)  # MJX needs it on the CPU; in time if jax has not computed yet

from vger_jax.arm.command import arm_command, summarize_arm  # noqa: E402
from vger_jax.arm.control import (
    AVOIDANCE,
    ArmConfig,
    ArmController,
    ControlStep,
    damped_pseudoinverse,
    enforce_limits,
    joint_velocity,
    limit_avoidance_velocity,
    make_controller,
    solve_saturated,
    solve_spd,
)
from vger_jax.arm.evaluate import compare_avoidance, place_base
from vger_jax.arm.kinematics import ArmKinematics, ee_position, forward_kinematics, link_positions
from vger_jax.arm.metrics import (
    clearance_values,
    limit_violations,
    path_deviation,
    sphere_clearance_series,
    task_space_reference,
    tracking_summary,
)
from vger_jax.arm.model import (
    MODELS,
    Arm,
    ArmModelError,
    ArmSpec,
    JointLimitError,
    arm_spec,
    check_configuration,
    closest_reachable,
    load_arm,
    quat_to_matrix,
    yaw_quat,
)
from vger_jax.arm.rollout import ArmRollout, arm_rollout

__all__ = [
    "AVOIDANCE",
    "Arm",
    "ArmConfig",
    "ArmController",
    "ArmKinematics",
    "ArmModelError",
    "ArmRollout",
    "ArmSpec",
    "ControlStep",
    "JointLimitError",
    "MODELS",
    "arm_command",
    "arm_rollout",
    "arm_spec",
    "check_configuration",
    "clearance_values",
    "closest_reachable",
    "compare_avoidance",
    "damped_pseudoinverse",
    "ee_position",
    "enforce_limits",
    "forward_kinematics",
    "joint_velocity",
    "limit_avoidance_velocity",
    "limit_violations",
    "link_positions",
    "load_arm",
    "make_controller",
    "path_deviation",
    "place_base",
    "quat_to_matrix",
    "solve_saturated",
    "solve_spd",
    "sphere_clearance_series",
    "summarize_arm",
    "task_space_reference",
    "tracking_summary",
    "yaw_quat",
]
