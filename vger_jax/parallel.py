"""Data parallelism over a device mesh: the batch axis of rollouts and sweeps, sharded.

The pieces are JAX's own (``jax.sharding.Mesh``, ``NamedSharding``, ``jax.shard_map``); this
module only fixes one convention so every batched entry point shards the same way:

* ``make_mesh()`` is a 1-D mesh over all devices (a mesh of one on a one-device machine);
* ``batch_map(fn, *args, mesh=mesh, in_axes=...)`` runs ``fn``, a function vectorised over
  the leading axis of its batched arguments, with that axis split over the mesh: each device
  runs ``fn`` on its own contiguous slice, with no communication; non-batched arguments
  (parameters, scalars) are replicated. A batch that the device count does not divide is
  padded by repeating its last element (so the padding is as finite as the data) and the
  outputs are cut back to the true batch size. The one-device path is the same code with a
  mesh of one;
* several hosts: call ``jax.distributed.initialize(...)`` first (docs/SCALING.md); the mesh
  then spans every process's devices, ``shard_batch`` builds global arrays from data that
  every process holds, and ``to_host`` gathers results back.

``jax.grad`` through ``batch_map`` works: the gradient of a replicated argument is summed
over the devices by ``shard_map``'s transpose.

Contract of ``fn``: row i of every output depends only on row i of the batched inputs (as
for a ``jax.vmap``-ed function), and every output leaf has the batch axis first. A function
that mixes rows (a mean over the batch, say) would see only its device's slice.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

BATCH_AXIS = "batch"


def make_mesh(devices: Sequence[Any] | None = None, axis_name: str = BATCH_AXIS) -> Mesh:
    """A 1-D mesh named ``axis_name`` over ``devices`` (default ``jax.devices()``: all devices,
    of every process after ``jax.distributed.initialize``; on one device a mesh of one)."""
    if not isinstance(axis_name, str) or not axis_name:
        raise ValueError(f"axis_name must be a non-empty str, got {axis_name!r}")
    devices = list(jax.devices() if devices is None else devices)
    if not devices:
        raise ValueError("make_mesh needs at least one device, got an empty list")
    if len({id(d) for d in devices}) != len(devices):
        raise ValueError(f"make_mesh got a device more than once: {devices}")
    return Mesh(np.array(devices, dtype=object), (axis_name,))


def _axis(mesh: Mesh, axis_name: str | tuple[str, ...] | None) -> tuple[str, ...]:
    """The mesh axes the batch is split over (default: all of them), checked."""
    if not isinstance(mesh, Mesh):
        raise TypeError(f"mesh must be a jax.sharding.Mesh (see make_mesh), got {type(mesh).__name__}")
    names = (
        tuple(mesh.axis_names)
        if axis_name is None
        else ((axis_name,) if isinstance(axis_name, str) else tuple(axis_name))
    )
    unknown = [n for n in names if n not in mesh.axis_names]
    if unknown or not names:
        raise ValueError(f"axis_name {axis_name!r} is not an axis of the mesh (axes {mesh.axis_names})")
    return names


def batch_spec(mesh: Mesh, axis_name: str | tuple[str, ...] | None = None) -> PartitionSpec:
    """PartitionSpec splitting the leading axis over ``axis_name`` (default: every mesh axis)."""
    names = _axis(mesh, axis_name)
    return PartitionSpec(names[0] if len(names) == 1 else names)


def shard_count(mesh: Mesh, axis_name: str | tuple[str, ...] | None = None) -> int:
    """Number of slices the batch axis is split into."""
    return int(np.prod([mesh.shape[n] for n in _axis(mesh, axis_name)]))


def _leading_size(tree: Any, what: str) -> int:
    leaves = jax.tree.leaves(tree)
    if not leaves:
        raise ValueError(f"{what} has no array leaves, so it has no batch axis")
    sizes = set()
    for leaf in leaves:
        shape = np.shape(leaf)
        if len(shape) == 0:
            raise ValueError(f"{what} has a scalar leaf; every batched leaf needs a leading batch axis")
        sizes.add(shape[0])
    if len(sizes) != 1:
        raise ValueError(
            f"{what} has leaves with different leading sizes {sorted(sizes)}; they must share the batch size"
        )
    (n,) = sizes
    if n == 0:
        raise ValueError(f"{what} has an empty batch (leading size 0)")
    return int(n)


def pad_batch(tree: Any, multiple: int) -> tuple[Any, int]:
    """Pads every leaf's leading axis up to a multiple of ``multiple`` by repeating the last row.

    Returns (padded tree, original batch size n). Repeating a real row keeps the padding as
    finite and in-domain as the data (zeros could sit inside an obstacle or make a 0/0).
    NumPy leaves stay NumPy (host side); others become jax arrays; works under jit.
    """
    if not isinstance(multiple, (int, np.integer)) or isinstance(multiple, bool) or multiple < 1:
        raise ValueError(f"multiple must be a positive int, got {multiple!r}")
    n = _leading_size(tree, "pad_batch's tree")
    extra = (-n) % int(multiple)
    if extra == 0:
        return tree, n

    def pad(x):
        if isinstance(x, np.ndarray):
            return np.concatenate([x, np.repeat(x[-1:], extra, axis=0)], axis=0)
        x = jnp.asarray(x)
        return jnp.concatenate([x, jnp.repeat(x[-1:], extra, axis=0)], axis=0)

    return jax.tree.map(pad, tree), n


def _global_array(x: Any, sharding: NamedSharding) -> jax.Array:
    """A global jax.Array with ``sharding`` from a value every process holds in full."""
    if isinstance(x, jax.Array):
        return jax.device_put(x, sharding)
    x = np.asarray(x)
    # From a callback, so each process only places its own devices' slices: the same call
    # works on one host and on many (where device_put of host data cannot address the rest).
    return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])


def shard_batch(tree: Any, mesh: Mesh, axis_name: str | tuple[str, ...] | None = None) -> Any:
    """Places every leaf with its leading axis split over the mesh (``NamedSharding(mesh,
    P(axis))``). The batch size must be a multiple of the shard count: ``pad_batch`` first
    otherwise. On several hosts every process passes the same full data."""
    spec = batch_spec(mesh, axis_name)
    count = shard_count(mesh, axis_name)
    n = _leading_size(tree, "shard_batch's tree")
    if n % count:
        raise ValueError(
            f"batch size {n} is not a multiple of the {count} shards of the mesh; "
            f"pad it first: pad_batch(tree, {count})"
        )
    sharding = NamedSharding(mesh, spec)
    return jax.tree.map(lambda x: _global_array(x, sharding), tree)


def replicate(tree: Any, mesh: Mesh) -> Any:
    """Places a full copy of every leaf on every device of the mesh (``P()``)."""
    if not isinstance(mesh, Mesh):
        raise TypeError(f"mesh must be a jax.sharding.Mesh (see make_mesh), got {type(mesh).__name__}")
    sharding = NamedSharding(mesh, PartitionSpec())
    return jax.tree.map(lambda x: _global_array(x, sharding), tree)


def to_host(tree: Any) -> Any:
    """NumPy copies of every leaf; arrays spread over several processes are all-gathered
    first (every process must call this, as with any collective)."""
    from jax.experimental import multihost_utils

    def get(x):
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            return np.asarray(multihost_utils.process_allgather(x, tiled=True))
        return np.asarray(x)

    return jax.tree.map(get, tree)


def _check_in_axes(in_axes: Any, n_args: int) -> tuple[int | None, ...]:
    if in_axes is None or (isinstance(in_axes, (int, np.integer)) and not isinstance(in_axes, bool)):
        in_axes = (in_axes,) * n_args
    in_axes = tuple(in_axes)  # pyright: ignore[reportArgumentType]  (a sequence here; anything else raises, as meant)
    if len(in_axes) != n_args:
        raise ValueError(f"in_axes has {len(in_axes)} entries for {n_args} positional arguments")
    for i, ax in enumerate(in_axes):
        if ax is not None and (isinstance(ax, bool) or ax != 0):
            raise ValueError(f"in_axes[{i}] must be 0 (batched on the leading axis) or None (replicated), got {ax!r}")
    if all(ax is None for ax in in_axes):
        raise ValueError("batch_map needs at least one batched argument (an in_axes entry of 0)")
    return tuple(None if ax is None else 0 for ax in in_axes)


@functools.lru_cache(maxsize=256)
def _compiled(
    fn: Callable,
    mesh: Mesh,
    axis: tuple[str, ...],
    in_axes: tuple[int | None, ...],
    static_items: tuple[tuple[str, Any], ...],
) -> Callable:
    """The jitted, sharded program for one (fn, mesh, axis, in_axes, statics)."""
    statics = dict(static_items)
    spec = PartitionSpec(axis[0] if len(axis) == 1 else axis)
    count = int(np.prod([mesh.shape[a] for a in axis]))
    in_specs = tuple(spec if ax == 0 else PartitionSpec() for ax in in_axes)

    def local(*args):
        return fn(*args, **statics)

    # check_vma=False: fn is any batch-vectorised function; with the check on, every scan
    # carry inside it would need explicit pcast-s to "varying". Rows never interact, so the
    # check has nothing to protect; gradients of replicated inputs are still psum-ed.
    mapped = jax.shard_map(local, mesh=mesh, in_specs=in_specs, out_specs=spec, check_vma=False)

    def run(*args):
        n = None
        padded = []
        for i, (arg, ax) in enumerate(zip(args, in_axes)):
            if ax == 0:
                m = _leading_size(arg, f"batch_map argument {i}")
                if n is not None and m != n:
                    raise ValueError(f"batch_map argument {i} has batch size {m}, an earlier batched argument {n}")
                n = m
                arg, _ = pad_batch(arg, count)
            padded.append(arg)
        try:
            out = mapped(*padded)
        except ValueError as err:
            if "out_specs" not in str(err) and "rank" not in str(err):
                raise
            raise ValueError(
                "batch_map: every output leaf of fn must have the batch axis first "
                f"(fn returned a leaf without it): {err}"
            ) from err
        if n % count:  # pyright: ignore[reportOptionalOperand]  (_check_in_axes requires a batched argument, so n is set)
            out = jax.tree.map(lambda o: o[:n], out)
        return out

    return jax.jit(run)


def batch_map(
    fn: Callable,
    *args: Any,
    mesh: Mesh | None = None,
    in_axes: Any = 0,
    axis_name: str | tuple[str, ...] | None = None,
    static: dict[str, Any] | None = None,
) -> Any:
    """Runs ``fn(*args, **static)`` with the leading axis of the batched args split over ``mesh``.

    fn: vectorised over the leading axis (row i of each output from row i of the batched
        inputs); every output leaf has that axis first. Pass the same function object each
        time (a module-level function, not a fresh lambda): the compiled program is cached
        per (fn, mesh, in_axes, static).
    args: pytrees. in_axes: 0 (batched: every leaf has the batch size B first) or None
        (replicated to every device), one per arg or one for all (default 0).
    mesh: a ``jax.sharding.Mesh`` (default ``make_mesh()``, all devices).
    axis_name: mesh axis (or tuple of axes) to split the batch over; default all axes.
    static: keyword arguments passed to fn as Python values (hashable; part of the cache key).

    Returns fn's outputs for the B rows (padding removed). For B divisible by the shard
    count they stay sharded over the mesh (``NamedSharding(mesh, P(axis))``); otherwise the
    cut-back outputs are laid out as XLA chooses (replicated, an all-gather).
    On several hosts, NumPy leaves (the same on every process) are placed as global arrays.
    """
    mesh = make_mesh() if mesh is None else mesh
    axis = _axis(mesh, axis_name)
    in_axes = _check_in_axes(in_axes, len(args))
    static_items = tuple(sorted((static or {}).items()))
    try:
        hash(static_items)
    except TypeError as err:
        raise TypeError(f"batch_map's static values must be hashable: {err}") from err
    cut = None
    if mesh.is_multi_process:
        # Several processes: host data (the same on every process) becomes global arrays,
        # padded on the host first; the padded rows are dropped from the outputs after.
        args, cut = _place_host_data(args, in_axes, mesh, axis)
    out = _compiled(fn, mesh, axis, in_axes, static_items)(*args)
    return out if cut is None else jax.tree.map(lambda o: o[:cut], out)


def _is_global(x: Any) -> bool:
    return isinstance(x, jax.core.Tracer) or (isinstance(x, jax.Array) and not x.is_fully_addressable)  # pyright: ignore[reportAttributeAccessIssue]  (jax.core is not re-exported by jax's __init__)


def _place_host_data(args, in_axes, mesh, axis):
    """Arguments as global arrays over a multi-process mesh: leaves that are already global
    (or traced) are kept; host and process-local leaves are placed, padding batched ones."""
    count = shard_count(mesh, axis)
    placed, cut = [], None
    for i, (arg, ax) in enumerate(zip(args, in_axes)):
        leaves = jax.tree.leaves(arg)
        if ax is None:
            placed.append(jax.tree.map(lambda x: x if _is_global(x) else replicate(np.asarray(x), mesh), arg))
        elif all(_is_global(x) for x in leaves):
            placed.append(arg)
        elif any(_is_global(x) for x in leaves):
            raise ValueError(
                f"batch_map argument {i} mixes global arrays with host data; place it all with shard_batch"
            )
        else:
            padded, n = pad_batch(jax.tree.map(np.asarray, arg), count)
            cut = n if n % count else cut
            placed.append(shard_batch(padded, mesh, axis))
    return tuple(placed), cut


__all__ = [
    "BATCH_AXIS",
    "batch_map",
    "batch_spec",
    "make_mesh",
    "pad_batch",
    "replicate",
    "shard_batch",
    "shard_count",
    "to_host",
]
