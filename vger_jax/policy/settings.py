"""Settings of a batch of policy rollouts (``vger run``'s rollout stage); paper values as defaults.

The policy itself (metric and base DS) is ``PolicyConfig``; these are the integration and
the judging of its trajectories. Frozen, validated at construction (every error at once).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

from vger_jax.policy.evaluation import DEFAULT_GOAL_TOLERANCE, DEFAULT_ROBOT_RADIUS, GUIDANCE_CHOICES
from vger_jax.policy.guidance import GuidanceConfig

Integrator = Literal["euler", "rk4"]
# The policy's base DS: geodesic guidance (around obstacles; the default) or none (the paper's attractor).
Guidance = Literal["geodesic", "none"]


@dataclasses.dataclass(frozen=True)
class RolloutSettings:
    """How a policy is rolled out and judged. Lengths in the field's (world) units, times in time units."""

    n_starts: int = 16  # random starts, clear of the surfaces (a scene task's own start is added)
    steps: int = 1000  # integration steps T
    dt: float = 0.01  # step size
    integrator: Integrator = "rk4"  # euler or rk4
    goal_tolerance: float = DEFAULT_GOAL_TOLERANCE  # distance at which a trajectory counts as arrived and holds still
    robot_radius: float = DEFAULT_ROBOT_RADIUS  # a trajectory collides when its minimum field value falls below this
    uncertainty_radius: float = 0.0  # beyond the paper: avoid f - r*u(x), r in normalised units; 0 = the paper
    guidance: Guidance = (
        "geodesic"  # base DS: geodesic (around obstacles, beyond the paper) or none (the paper's attractor)
    )
    guidance_config: GuidanceConfig = dataclasses.field(
        default_factory=GuidanceConfig
    )  # the geodesic guidance's grid and clearance
    compare_policies: bool = False  # also roll the other policy out on the same starts (written under compare/)

    def __post_init__(self):
        errors = []
        if self.n_starts < 0:
            errors.append(f"n_starts must be >= 0 (got {self.n_starts})")
        if self.steps < 1:
            errors.append(f"steps must be >= 1 (got {self.steps})")
        if not (math.isfinite(self.dt) and self.dt > 0):
            errors.append(f"dt must be finite and > 0 (got {self.dt})")
        if self.integrator not in ("euler", "rk4"):
            errors.append(f"integrator must be euler or rk4 (got {self.integrator!r})")
        for name in ("goal_tolerance", "robot_radius", "uncertainty_radius"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                errors.append(f"{name} must be finite and >= 0 (got {value})")
        if self.guidance not in GUIDANCE_CHOICES:
            errors.append(f"guidance must be one of {', '.join(GUIDANCE_CHOICES)} (got {self.guidance!r})")
        if self.guidance_config.resolution < 4:
            errors.append(f"guidance_config.resolution must be >= 4 (got {self.guidance_config.resolution})")
        if errors:
            raise ValueError("invalid RolloutSettings: " + "; ".join(errors))

    def replace(self, **changes) -> RolloutSettings:
        return dataclasses.replace(self, **changes)
