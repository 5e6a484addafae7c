"""Hyperparameter sweeps: ``jit(vmap(train))`` over seeds and array-valued settings.

* ``udf_sweep(cloud, grid, seeds)``: UDF fits (σ, ω0, learning rate, loss weights … × seeds),
  scored by held-out field error;
* ``policy_sweep(problem, grid, seeds)``: metric-policy rollouts (k, β, ε, attractor, dt …),
  scored by success, collision, clearance and path length, on a ``scene_problem`` or a
  ``udf_problem``;
* ``vger sweep`` (CSV, JSON, figure, resumable) is ``vger_jax.commands.sweep``; the figures are
  ``vger_jax.viz.sweep_figures``.

Settings that change shapes (network size, batch sizes, steps, integrator) are static: the
runs are grouped by them, one compile per group. See ``grid.py`` for the grid syntax.
"""

from vger_jax._deprecated import forward
from vger_jax.sweep.grid import SweepGridError, SweepSpace, parse_grid, validate_grid
from vger_jax.sweep.policy import (
    POLICY_SPACE,
    PolicyProblem,
    RolloutSettings,
    policy_sweep_function,
    scene_problem,
    udf_problem,
)
from vger_jax.sweep.runner import as_grid, mesh_sweep_fn, policy_sweep, udf_sweep
from vger_jax.sweep.table import SweepResult
from vger_jax.sweep.udf import UDF_SPACE, HeldOut, udf_sweep_function

__all__ = [
    "HeldOut",
    "POLICY_SPACE",
    "PolicyProblem",
    "RolloutSettings",
    "SweepGridError",
    "SweepResult",
    "SweepSpace",
    "UDF_SPACE",
    "as_grid",
    "mesh_sweep_fn",
    "parse_grid",
    "policy_sweep",
    "policy_sweep_function",
    "scene_problem",
    "udf_problem",
    "udf_sweep",
    "udf_sweep_function",
    "validate_grid",
]

# Moved out of the stage package (the command writes files, the figures draw): old names still
# resolve, with a DeprecationWarning naming the new place.
__getattr__ = forward(
    __name__,
    {
        "vger_jax.commands.sweep": ("SweepMismatchError", "SweepStore", "summarize_sweep", "sweep_command"),
        "vger_jax.viz.sweep_figures": ("plot_heatmap", "plot_lines", "sweep_figure"),
    },
)
