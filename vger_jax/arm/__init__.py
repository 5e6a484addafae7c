"""The task-space policy on a robot arm (paper §3.3, "pull the DS into configuration space").

``load_arm(name)`` gives a shipped MJCF model placed in the scene; ``forward_kinematics``
its end-effector and link-sphere positions and Jacobians (the arm's ``kinematics``: the
hinge-chain recursion by default, or MJX); ``make_controller(policy,
ArmConfig())`` the damped least-squares controller with joint-limit avoidance and, beyond the
paper, whole-arm avoidance; ``arm_rollout`` batched, differentiable joint-space rollouts
(kinematic, or MJX dynamics with servos); ``arm.metrics`` the path, clearance and limit
metrics; ``compare_avoidance`` / ``place_base`` whole-arm vs end-effector-only control on
exact geometry; ``compute_arm_rollouts`` a batch driven by a UDF's policy and measured, as one
value (``vger arm`` is ``vger_jax.commands.arm``).
"""

from vger_jax._deprecated import forward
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
from vger_jax.arm.drive import ArmOutcome, ArmRun, arm_starts, compute_arm_rollouts
from vger_jax.arm.evaluate import compare_avoidance, place_base
from vger_jax.arm.kinematics import (
    ArmKinematics,
    ChainKinematicsError,
    ee_position,
    forward_kinematics,
    link_positions,
)
from vger_jax.arm.metrics import (
    clearance_values,
    limit_violations,
    path_deviation,
    sphere_clearance_series,
    task_space_reference,
    tracking_summary,
)
from vger_jax.arm.model import (
    KINEMATICS_METHODS,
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
    "ChainKinematicsError",
    "ControlStep",
    "JointLimitError",
    "KINEMATICS_METHODS",
    "MODELS",
    "ArmOutcome",
    "ArmRun",
    "arm_rollout",
    "arm_starts",
    "compute_arm_rollouts",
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
    "task_space_reference",
    "tracking_summary",
    "yaw_quat",
]

# ``vger arm``'s command left the stage package; its old names resolve, with a DeprecationWarning.
__getattr__ = forward(__name__, {"vger_jax.commands.arm": ("arm_command", "summarize_arm")})
