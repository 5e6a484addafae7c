"""Where rollouts start: random starts clear of the surfaces, in the box around the points and the goal."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

# Rejection rounds of ``sample_starts`` before it gives up on a box with too little free space.
MAX_SAMPLING_ROUNDS = 50
# Share of the box's largest side ``start_box`` adds on each side.
START_BOX_PAD = 0.1


def sample_starts(
    field: Any,
    n: int,
    lo,
    hi,
    *,
    goal,
    min_clearance: float,
    min_goal_distance: float,
    seed: int = 0,
    keep: Callable[[np.ndarray], np.ndarray] | None = None,
) -> np.ndarray:
    """``n`` starts (n, 3) uniform in the box [lo, hi] (3,), at least ``min_clearance`` from
    the surfaces (by the field) and ``min_goal_distance`` from the goal; ``keep`` (candidates
    (M, 3) -> (M,) bool), if given, must accept them too (e.g. ``SeenSpace.contains``: only
    space the scan saw). Raises ValueError when the box has too little such space to find them."""
    if n <= 0:
        raise ValueError(f"random_starts must be > 0, got {n}")
    rng = np.random.default_rng(seed)
    lo, hi, goal = np.asarray(lo, np.float64), np.asarray(hi, np.float64), np.asarray(goal, np.float64)
    # Signed where the field has it: an unsigned distance is large again deep inside a solid.
    evaluate = jax.jit(lambda f, x: f.signed(x) if hasattr(f, "signed") else f(x))
    found: list[np.ndarray] = []
    count, tries = 0, 0
    while count < n:
        tries += 1
        if tries > MAX_SAMPLING_ROUNDS:
            raise ValueError(
                f"found only {count} of {n} starts with clearance >= {min_clearance} in the box {lo.tolist()}..{hi.tolist()}"
                + (" and in the space the scan saw" if keep is not None else "")
                + "; lower min_clearance or give --start"
            )
        candidates = rng.uniform(lo, hi, (max(4 * n, 256), 3))
        distance = np.asarray(evaluate(field, jnp.asarray(candidates, jnp.float32)))
        ok = (distance >= min_clearance) & (np.linalg.norm(candidates - goal, axis=-1) >= min_goal_distance)
        if keep is not None:
            ok &= np.asarray(keep(candidates), bool)
        found.append(candidates[ok])
        count += int(ok.sum())
    return np.concatenate(found)[:n]


def start_box(points, goal) -> tuple[np.ndarray, np.ndarray]:
    """The box random starts are drawn in: the points' and the goal's bounding box, 10% larger
    on each side; [-1, 1]^3 without points."""
    goal = np.asarray(goal, np.float64)
    if points is None or not len(points):
        return -np.ones(3), np.ones(3)
    lo, hi = np.minimum(points.min(0), goal), np.maximum(points.max(0), goal)
    pad = START_BOX_PAD * float(np.max(hi - lo))
    return lo - pad, hi + pad


__all__ = ["MAX_SAMPLING_ROUNDS", "START_BOX_PAD", "sample_starts", "start_box"]
