"""The paper's reported numbers and the statistics the paper-preset experiment tables share:
bootstrap 95 % intervals over seeds (and the rollouts within a seed), and "paper beside ours"
rows. No jax, no open3d: the GPU script and the CPU tables both import this.

The paper's numbers are from its real scenes (PAPER_NOTES.md §4); ours are synthetic scenes
of the same names, so a row of theirs beside a row of ours compares orderings, not values.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

# Table 1 of the paper: ICP-aligned Chamfer in [-1, 1] (lower is better).
PAPER_CHAMFER = {
    "DepthAnything-V2": {
        "garden": 0.222,
        "bench": 0.033,
        "table": 0.065,
        "office": 0.065,
        "stone": 0.259,
        "cabinet": 0.148,
    },
    "VGGT (single image)": {
        "garden": 0.109,
        "bench": 0.068,
        "table": 0.094,
        "office": 0.062,
        "stone": 0.296,
        "cabinet": 0.121,
    },
    "DUSt3R (single image)": {
        "garden": 0.266,
        "bench": 0.049,
        "table": 0.045,
        "office": 0.054,
        "stone": 0.283,
        "cabinet": 0.090,
    },
    "VGER": {"garden": 0.075, "bench": 0.029, "table": 0.030, "office": 0.047, "stone": 0.096, "cabinet": 0.044},
}
# Table 2: DFD / |start - goal| against the rollout on the ground-truth structure ("Indoor" = our office).
PAPER_DFD = {
    "VGER": {"bench": 0.087, "garden": 0.232, "office": 0.111, "table": 0.211, "cabinet": 0.127, "stone": 0.109},
    "DA-V2": {"bench": 0.098, "garden": 0.245, "office": 0.203, "table": 0.245, "cabinet": 0.322, "stone": 0.190},
}
# Frame-count ablation, table scene, Chamfer.
PAPER_FRAMES = {3: 0.042, 5: 0.031, 7: 0.033, 10: 0.030, 15: 0.029}

# Which paper row each of our structures / methods stands beside.
PAPER_ROW_OF = {
    "fusion": "VGER",
    "single_smeared": "DepthAnything-V2",
    "vggt_1view": "VGGT (single image)",
    "dust3r_1view": "DUSt3R (single image)",
}
PAPER_DFD_ROW_OF = {"fusion": "VGER", "single_smeared": "DA-V2"}

BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 0


def bootstrap_mean_ci(
    groups: Sequence[Sequence[float]],
    *,
    resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
    level: float = 0.95,
) -> dict:
    """Mean and percentile bootstrap interval of a two-level sample: ``groups`` is one list of
    values per seed (rollouts of that seed; a single value for a per-seed score). Each resample
    draws the seeds with replacement, then the values within each drawn seed with replacement,
    and takes the mean of all drawn values. Non-finite values are dropped (and counted).

    Returns {"mean", "lo", "hi", "n_seeds", "n", "dropped"}; lo = hi = mean with one value,
    all None with none. With 3 seeds the seed level of the interval is coarse: say so."""
    clean = [np.asarray([v for v in g if v is not None and math.isfinite(v)], np.float64) for g in groups]
    dropped = sum(len(g) for g in groups) - sum(len(g) for g in clean)
    clean = [g for g in clean if len(g)]
    n = sum(len(g) for g in clean)
    if not clean:
        return {"mean": None, "lo": None, "hi": None, "n_seeds": 0, "n": 0, "dropped": dropped}
    mean = float(np.mean(np.concatenate(clean)))
    if n == 1:
        return {"mean": mean, "lo": mean, "hi": mean, "n_seeds": 1, "n": 1, "dropped": dropped}
    rng = np.random.default_rng(seed)
    stats = np.empty(resamples)
    k = len(clean)
    for r in range(resamples):
        picked = rng.integers(0, k, k)
        total, count = 0.0, 0
        for i in picked:
            g = clean[i]
            draw = g[rng.integers(0, len(g), len(g))]
            total += draw.sum()
            count += len(draw)
        stats[r] = total / count
    alpha = (1.0 - level) / 2.0
    lo, hi = np.quantile(stats, [alpha, 1.0 - alpha])
    return {"mean": mean, "lo": float(lo), "hi": float(hi), "n_seeds": k, "n": n, "dropped": dropped}


def fmt_ci(ci: dict | None, digits: int = 3) -> str:
    """ "0.123 [0.100, 0.150]" (95 % interval), or "—" when there is nothing."""
    if not ci or ci.get("mean") is None:
        return "—"
    m, lo, hi = ci["mean"], ci["lo"], ci["hi"]
    if lo == hi:
        return f"{m:.{digits}f}"
    return f"{m:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def paper_cell(table: dict, row: str | None, scene: str, digits: int = 3) -> str:
    if row is None or row not in table or scene not in table[row]:
        return "—"
    return f"{table[row][scene]:.{digits}f}"
