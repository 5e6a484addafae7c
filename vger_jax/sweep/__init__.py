"""Hyperparameter sweeps: ``jit(vmap(train))`` over seeds and array-valued settings.

* ``udf_sweep(cloud, grid, seeds)``: UDF fits (σ, ω0, learning rate, loss weights … × seeds),
  scored by held-out field error;
* ``policy_sweep(problem, grid, seeds)``: metric-policy rollouts (k, β, ε, attractor, dt …),
  scored by success, collision, clearance and path length, on a ``scene_problem`` or a
  ``udf_problem``;
* ``sweep_command`` / ``summarize_sweep``: ``vger sweep`` (CSV, JSON, figure, resumable).

Settings that change shapes (network size, batch sizes, steps, integrator) are static: the
runs are grouped by them, one compile per group. See ``grid.py`` for the grid syntax.
"""

from vger_jax.sweep.command import SweepMismatchError, SweepStore, policy_sweep, summarize_sweep, sweep_command, udf_sweep
from vger_jax.sweep.grid import SweepGridError, SweepSpace, parse_grid, validate_grid
from vger_jax.sweep.policy import (
    POLICY_SPACE,
    PolicyProblem,
    RolloutSettings,
    policy_sweep_function,
    scene_problem,
    udf_problem,
)
from vger_jax.sweep.table import SweepResult, plot_heatmap, plot_lines, sweep_figure
from vger_jax.sweep.udf import UDF_SPACE, HeldOut, udf_sweep_function

__all__ = [
    "HeldOut",
    "POLICY_SPACE",
    "PolicyProblem",
    "RolloutSettings",
    "SweepGridError",
    "SweepMismatchError",
    "SweepResult",
    "SweepSpace",
    "SweepStore",
    "UDF_SPACE",
    "parse_grid",
    "plot_heatmap",
    "plot_lines",
    "policy_sweep",
    "policy_sweep_function",
    "scene_problem",
    "summarize_sweep",
    "sweep_command",
    "sweep_figure",
    "udf_problem",
    "udf_sweep",
    "udf_sweep_function",
    "validate_grid",
]
