"""The cup scene shared by the guidance, eikonal and sweep tests: a U (a cup on its side) open
towards -x, so a start at -x faces its bottom and the paper's policy stalls inside it."""

import numpy as np

from vger_jax.policy import fields as F

LO, HI = np.full(3, -1.5), np.full(3, 1.5)  # the box the guidance grid covers
CUP_GOAL = np.array([1.0, 0.0, 0.0])
# Off the cup's symmetry planes: on them the geodesic distance has a ridge (two equal ways
# round) and the direction is decided by rounding.
CUP_STARTS = np.array([[-1.0, 0.05, 0.02], [-1.0, 0.15, 0.1], [-0.8, -0.1, 0.05]])


def cup_field():
    """The U as a signed distance field (union of three boxes)."""
    return F.union(
        F.box((0.3, 0.0, 0.0), (0.05, 0.5, 0.5)),
        F.box((0.0, 0.45, 0.0), (0.3, 0.05, 0.5)),
        F.box((0.0, -0.45, 0.0), (0.3, 0.05, 0.5)),
    )
