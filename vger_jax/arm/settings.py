"""Settings of an arm run (``vger run``'s arm stage, ``vger arm``'s defaults): model, control
horizon, which avoidance, and the task-space policy the arm follows."""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

from vger_jax.arm.control import ArmConfig
from vger_jax.policy.guidance import GuidanceConfig
from vger_jax.policy.metric import PolicyConfig

ArmModelName = Literal["panda", "planar3"]


def _arm_policy() -> PolicyConfig:
    # Slower and stiffer near the goal than the point policy: joint velocities stay in their limits.
    return PolicyConfig(gain=2.0, max_speed=0.5)


@dataclasses.dataclass(frozen=True)
class ArmSettings:
    """How the arm is driven and judged. Lengths in metres, times in seconds, angles in radians."""

    model: ArmModelName = "panda"  # shipped MJCF model: panda (7-DoF) or planar3
    steps: int = 600  # control steps
    dt: float = 0.01  # control period, s
    compare: bool = True  # also run the other avoidance mode (control.avoidance) and report both
    dynamics: bool = False  # step MJX dynamics with servos tracking the commanded joint velocity
    goal_tolerance: float = 0.01  # end-effector distance at which the arm counts as arrived, m
    batch: int = 1  # rollouts: the home pose, then perturbations of it
    q0_spread: float = 0.3  # half-width of the uniform joint perturbation of the extra starts, rad
    policy: PolicyConfig = dataclasses.field(default_factory=_arm_policy)  # the task-space policy
    guidance: Literal["geodesic", "none"] = (
        "geodesic"  # the task-space policy's base DS: geodesic (beyond the paper) or none (the paper's attractor)
    )
    guidance_config: GuidanceConfig = dataclasses.field(
        default_factory=GuidanceConfig
    )  # the geodesic guidance's grid and clearance
    control: ArmConfig = dataclasses.field(default_factory=ArmConfig)  # the joint-space controller

    def __post_init__(self):
        errors = []
        if self.model not in ("panda", "planar3"):
            errors.append(f"model must be panda or planar3 (got {self.model!r})")
        for name in ("steps", "batch"):
            if getattr(self, name) < 1:
                errors.append(f"{name} must be >= 1 (got {getattr(self, name)})")
        if not (math.isfinite(self.dt) and self.dt > 0):
            errors.append(f"dt must be finite and > 0 (got {self.dt})")
        for name in ("goal_tolerance", "q0_spread"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                errors.append(f"{name} must be finite and >= 0 (got {value})")
        if self.control.avoidance not in ("whole_arm", "ee"):
            errors.append(f"control.avoidance must be whole_arm or ee (got {self.control.avoidance!r})")
        if self.guidance not in ("geodesic", "none"):
            errors.append(f"guidance must be geodesic or none (got {self.guidance!r})")
        if errors:
            raise ValueError("invalid ArmSettings: " + "; ".join(errors))

    def replace(self, **changes) -> ArmSettings:
        return dataclasses.replace(self, **changes)
