"""The six synthetic scenes, named after the paper's (Sec. 4): bench, garden, table, office,
stone, cabinet.

They are not the paper's real scenes; they are compositions of primitives sized like them
(about 2 m across, metres, z up, floor top at z = 0) that exercise what the paper tests:

* bench: two benches; trajectories go over a low stone bench and over a backrest from behind.
* garden: a potted plant, a bush and a curb; trajectories curve around the plant and over the curb.
* table: a table with a cup and a book; trajectories go around a leg, under the top, past the cup.
* office: a desk against a wall, a monitor, books and a chair; trajectories run along the
  desk surface and over the chair's back.
* stone: an object-centric lumpy rock (a union of spheres) and pebbles.
* cabinet: an object-centric cabinet seen from the front; trajectories start behind it, on
  the side the input view does not see.

Every scene's input camera looks at it from the front (-y side), elevated; the synthetic video
orbits it (the office, backed by a wall, uses Seva's forward-facing lemniscate instead).
"""

from __future__ import annotations

# pyright: reportArgumentType=false
# (the Scene table passes tuples and lists where Scene declares np.ndarray: __post_init__ converts them)
import functools

from vger_jax.host.cameras import DEFAULT_FOV_DEG
from vger_jax.policy.fields import box, sphere
from vger_jax.scenes.primitives import Part, upright_cylinder
from vger_jax.scenes.scene import Scene

SCENE_NAMES = ("bench", "garden", "table", "office", "stone", "cabinet")

# The region of interest shared by the floor scenes: the 2 m x 2 m floor and 1.3 m above it.
_BOUNDS_MIN = (-1.0, -1.0, 0.0)
_BOUNDS_MAX = (1.0, 1.0, 1.3)


def _floor(color, half: float = 1.0) -> Part:
    # A 5 cm slab rather than a half-space: the mesh must be finite, and the field must be
    # the mesh's solid exactly.
    return Part("floor", box((0.0, 0.0, -0.025), (half, half, 0.025)), color)


def _legs(prefix: str, xs, ys, radius: float, z0: float, z1: float, color) -> list[Part]:
    return [
        Part(f"{prefix}-{i}", upright_cylinder(x, y, z0, z1, radius), color)
        for i, (x, y) in enumerate((x, y) for x in xs for y in ys)
    ]


def _bench() -> Scene:
    wood, dark_wood, metal, stone = (0.62, 0.42, 0.24), (0.50, 0.32, 0.18), (0.25, 0.25, 0.28), (0.70, 0.68, 0.62)
    parts = [
        _floor((0.55, 0.60, 0.50)),
        Part("seat", box((0.0, 0.15, 0.44), (0.6, 0.18, 0.025)), wood),
        # The backrest sits on the seat: no slot between them for a trajectory to thread.
        Part("backrest", box((0.0, 0.31, 0.665), (0.6, 0.02, 0.2)), dark_wood),
        *_legs("leg", (-0.52, 0.52), (0.01, 0.29), 0.03, 0.0, 0.415, metal),
        Part("low-bench", box((0.0, -0.45, 0.16), (0.45, 0.12, 0.16)), stone),
    ]
    return Scene(
        name="bench",
        description="a backed park bench and a low stone bench in front of it",
        parts=tuple(parts),
        bounds_min=_BOUNDS_MIN,
        bounds_max=_BOUNDS_MAX,
        look_at=(0.0, 0.0, 0.35),
        input_eye=(-1.1, -1.8, 1.2),
        fov_deg=DEFAULT_FOV_DEG,
        video_preset="orbit",
        task_names=("over the low bench", "over the backrest from behind"),
        starts=[(-0.15, -0.85, 0.15), (0.2, 0.75, 0.3)],
        goals=[(0.1, -0.18, 0.5), (-0.1, -0.1, 1.0)],
    )


def _garden() -> Scene:
    leaf, leaf2, leaf3 = (0.20, 0.55, 0.20), (0.28, 0.62, 0.22), (0.16, 0.48, 0.18)
    parts = [
        _floor((0.35, 0.55, 0.25)),
        Part("curb", box((0.0, -0.45, 0.06), (0.9, 0.06, 0.06)), (0.65, 0.65, 0.62)),
        Part("pot", upright_cylinder(0.1, 0.15, 0.0, 0.25, 0.15), (0.70, 0.38, 0.25)),
        Part("stem", upright_cylinder(0.1, 0.15, 0.25, 0.55, 0.02), (0.35, 0.30, 0.15)),
        Part("foliage-top", sphere((0.1, 0.15, 0.70), 0.18), leaf),
        Part("foliage-right", sphere((0.25, 0.08, 0.60), 0.12), leaf2),
        Part("foliage-left", sphere((-0.03, 0.22, 0.62), 0.12), leaf3),
        Part("bush", sphere((-0.55, 0.45, 0.15), 0.2), (0.12, 0.38, 0.14)),
        Part("step", box((0.55, 0.5, 0.04), (0.2, 0.2, 0.04)), (0.60, 0.58, 0.55)),
    ]
    return Scene(
        name="garden",
        description="a potted plant, a bush, a stepping stone and a curb on grass",
        parts=tuple(parts),
        bounds_min=_BOUNDS_MIN,
        bounds_max=_BOUNDS_MAX,
        look_at=(0.0, 0.0, 0.3),
        input_eye=(-0.8, -1.9, 1.2),
        fov_deg=DEFAULT_FOV_DEG,
        video_preset="orbit",
        task_names=("around the plant", "over the curb"),
        starts=[(-0.45, -0.05, 0.8), (0.3, -0.85, 0.3)],
        goals=[(0.6, 0.4, 0.8), (0.45, -0.15, 0.1)],
    )


def _table() -> Scene:
    parts = [
        _floor((0.62, 0.55, 0.47)),
        Part("top", box((0.0, 0.0, 0.72), (0.5, 0.32, 0.02)), (0.85, 0.82, 0.75)),
        *_legs("leg", (-0.44, 0.44), (-0.26, 0.26), 0.03, 0.0, 0.70, (0.30, 0.22, 0.15)),
        Part("cup", upright_cylinder(0.22, 0.05, 0.74, 0.84, 0.045), (0.80, 0.20, 0.15)),
        Part("book", box((-0.2, -0.05, 0.755), (0.12, 0.09, 0.015)), (0.20, 0.35, 0.70)),
    ]
    return Scene(
        name="table",
        description="a four-legged table with a cup and a book on it",
        parts=tuple(parts),
        bounds_min=_BOUNDS_MIN,
        bounds_max=_BOUNDS_MAX,
        look_at=(0.0, 0.0, 0.45),
        input_eye=(0.9, -1.8, 1.3),
        fov_deg=DEFAULT_FOV_DEG,
        video_preset="orbit",
        task_names=("around a table leg", "under the table top", "past the cup"),
        starts=[(0.52, -0.75, 0.3), (-0.85, 0.05, 1.0), (0.55, 0.4, 0.82)],
        goals=[(0.36, 0.1, 0.3), (-0.15, 0.0, 0.45), (-0.05, -0.25, 0.8)],
    )


def _office() -> Scene:
    wood, black, chair = (0.66, 0.50, 0.34), (0.10, 0.10, 0.12), (0.25, 0.30, 0.45)
    parts = [
        _floor((0.45, 0.45, 0.50)),
        Part("wall", box((0.0, 0.93, 0.7), (1.0, 0.03, 0.7)), (0.85, 0.82, 0.72)),
        Part("desk-top", box((0.0, 0.55, 0.74), (0.6, 0.3, 0.02)), wood),
        Part("desk-left", box((-0.57, 0.55, 0.36), (0.03, 0.28, 0.36)), wood),
        Part("desk-right", box((0.57, 0.55, 0.36), (0.03, 0.28, 0.36)), wood),
        Part("monitor", box((0.0, 0.72, 1.0), (0.25, 0.02, 0.15)), black),
        Part("monitor-stand", upright_cylinder(0.0, 0.74, 0.76, 0.85, 0.03), black),
        Part("books", box((0.3, 0.45, 0.81), (0.1, 0.12, 0.05)), (0.75, 0.25, 0.20)),
        Part("chair-seat", box((0.1, -0.05, 0.45), (0.22, 0.22, 0.03)), chair),
        Part("chair-back", box((0.1, -0.25, 0.69), (0.22, 0.02, 0.21)), chair),
        *_legs("chair-leg", (-0.09, 0.29), (-0.24, 0.14), 0.02, 0.0, 0.42, black),
    ]
    return Scene(
        name="office",
        description="a desk against a wall with a monitor and books, and a chair in front",
        parts=tuple(parts),
        # The wall's back face (y > 0.9) is outside: no camera in front of a wall sees it.
        bounds_min=_BOUNDS_MIN,
        bounds_max=(1.0, 0.9, 1.4),
        look_at=(0.0, 0.35, 0.6),
        input_eye=(0.4, -1.7, 1.35),
        fov_deg=DEFAULT_FOV_DEG,
        # An orbit would pass behind the wall; Seva's forward-facing lemniscate stays in front.
        video_preset="lemniscate",
        task_names=("along the desk, over the books", "over the chair back"),
        starts=[(-0.5, 0.45, 0.85), (0.1, -0.6, 0.6)],
        goals=[(0.55, 0.3, 0.95), (0.05, 0.3, 1.05)],
    )


def _stone() -> Scene:
    rock, rock2, rock3 = (0.52, 0.50, 0.47), (0.45, 0.43, 0.40), (0.58, 0.55, 0.50)
    parts = [
        _floor((0.76, 0.70, 0.55)),
        Part("rock-core", sphere((0.0, 0.0, 0.18), 0.30), rock),
        Part("rock-right", sphere((0.24, 0.10, 0.14), 0.22), rock2),
        Part("rock-left", sphere((-0.20, -0.08, 0.12), 0.20), rock3),
        Part("rock-front-top", sphere((0.06, -0.12, 0.36), 0.15), rock2),
        Part("rock-back-top", sphere((-0.06, 0.12, 0.40), 0.14), rock3),
        Part("pebble-1", sphere((0.60, -0.40, 0.05), 0.08), rock3),
        Part("pebble-2", sphere((-0.55, 0.45, 0.04), 0.06), rock2),
    ]
    return Scene(
        name="stone",
        description="one lumpy rock (a union of spheres) and two pebbles on sand",
        parts=tuple(parts),
        bounds_min=_BOUNDS_MIN,
        bounds_max=_BOUNDS_MAX,
        look_at=(0.0, 0.0, 0.2),
        input_eye=(1.2, -1.5, 1.0),
        fov_deg=DEFAULT_FOV_DEG,
        video_preset="orbit",
        task_names=("over the stone", "around the stone from behind"),
        starts=[(-0.75, -0.25, 0.2), (0.15, 0.75, 0.25)],
        goals=[(0.75, 0.2, 0.35), (-0.1, -0.75, 0.3)],
    )


def _cabinet() -> Scene:
    wood, dark, metal = (0.55, 0.35, 0.20), (0.42, 0.26, 0.15), (0.75, 0.75, 0.78)
    parts = [
        _floor((0.70, 0.70, 0.72)),
        Part("body", box((0.0, 0.10, 0.50), (0.30, 0.22, 0.50)), wood),
        Part("top", box((0.0, 0.10, 1.015), (0.33, 0.25, 0.015)), dark),
        Part("handle-right", box((0.22, -0.13, 0.60), (0.012, 0.01, 0.08)), metal),
        Part("handle-left", box((-0.22, -0.13, 0.60), (0.012, 0.01, 0.08)), metal),
        Part("vase", upright_cylinder(-0.1, 0.1, 1.03, 1.19, 0.06), (0.30, 0.45, 0.65)),
    ]
    return Scene(
        name="cabinet",
        description="a cabinet with a vase on top, photographed from the front",
        parts=tuple(parts),
        bounds_min=_BOUNDS_MIN,
        bounds_max=_BOUNDS_MAX,
        look_at=(0.0, 0.1, 0.5),
        input_eye=(0.6, -1.9, 1.3),
        fov_deg=DEFAULT_FOV_DEG,
        video_preset="orbit",
        task_names=("from behind around to the front", "along the back"),
        starts=[(0.25, 0.75, 0.45), (0.55, 0.6, 0.3)],
        goals=[(-0.5, -0.45, 0.55), (-0.5, 0.25, 0.7)],
    )


_BUILDERS = {
    "bench": _bench,
    "garden": _garden,
    "table": _table,
    "office": _office,
    "stone": _stone,
    "cabinet": _cabinet,
}


@functools.cache
def get_scene(name: str) -> Scene:
    """The synthetic scene called ``name`` (one of ``SCENE_NAMES``); ValueError otherwise."""
    if name not in _BUILDERS:
        raise ValueError(f"unknown scene {name!r}; valid scenes: {', '.join(SCENE_NAMES)}")
    return _BUILDERS[name]()


def all_scenes() -> tuple[Scene, ...]:
    return tuple(get_scene(n) for n in SCENE_NAMES)
