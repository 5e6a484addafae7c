"""A trained UDF as a value: SIREN parameters + config + the normalisation that maps the
user's frame into the network's [-1, 1] frame.

``udf(x)`` takes points (..., 3) in the cloud's own units and returns distances (...) in the
same units. ``UDF`` is a pytree (its parameters and transform are leaves; the config is
static), so it can be passed through ``jit``, ``vmap`` and ``grad`` — including
``jax.grad(loss)(udf)`` for gradients with respect to the network weights.

With a distance ``grid`` (``config.far_field == "grid"``, see ``grid.py``) the field is the
SIREN near the surface blended into exact distances to the full cloud away from it; the grid
is saved beside the parameters (``udf_grid.npz``). Folders without one load as before.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization, struct

from vger_jax import layout
from vger_jax.storage import atomic_save_npz, atomic_write_bytes, atomic_write_json
from vger_jax.udf.config import UDFConfig
from vger_jax.udf.grid import blend_for_config
from vger_jax.udf.siren import Siren, init_siren, siren_for

FORMAT_VERSION = 1
PARAMS_FILE = layout.UDF_PARAMS_FILE
META_FILE = layout.UDF_META_FILE
POINTS_FILE = layout.TRAINING_POINTS_FILE
GRID_FILE = layout.UDF_GRID_FILE


class UDFFormatError(ValueError):
    """A UDF folder that is missing, incomplete, corrupt or of another format version."""


@struct.dataclass
class UDF:
    params: Any  # flax SIREN parameters (a nested dict or FrozenDict)
    center: jax.Array  # (3,) normalisation centre, user units
    scale: jax.Array  # () normalisation scale: x_n = (x − center) / scale
    config: UDFConfig = struct.field(pytree_node=False)
    grid: jax.Array | None = None  # (G, G, G) exact distances to the full cloud, normalised frame (grid.py)

    @property
    def module(self) -> Siren:
        return siren_for(self.config)

    def normalized(self, xn: jax.Array) -> jax.Array:
        """The field in the normalised frame: distances (...) at normalised points (..., 3): the
        SIREN, blended with the distance grid when there is one."""
        f: jax.Array = self.module.apply({"params": self.params}, xn)  # pyright: ignore[reportAssignmentType]  (flax's apply returns the output alone without mutable)
        if self.grid is None:
            return f
        return blend_for_config(f, xn, self.grid, self.config)

    def network(self, xn: jax.Array) -> jax.Array:
        """The SIREN alone (no grid), normalised units at normalised points (..., 3)."""
        return self.module.apply({"params": self.params}, xn)  # pyright: ignore[reportReturnType]  (flax's apply returns the output alone without mutable)

    def __call__(self, x: jax.Array) -> jax.Array:
        """Unsigned distance (...) at points x (..., 3), both in the cloud's own units."""
        x = jnp.asarray(x)
        xn = (x - self.center.astype(x.dtype)) / self.scale.astype(x.dtype)
        return self.scale.astype(x.dtype) * self.normalized(xn)

    # --- persistence ---
    def save(self, directory: str | Path, training_points: np.ndarray | None = None) -> Path:
        """Writes the UDF into ``directory`` (created if needed).

        Each file is written atomically; ``udf.json`` is written last and holds the SHA-256
        of the parameter file, so a half-written save is detected on load.
        ``training_points`` (N, 3), user units, are kept beside it for figures and reports.
        """
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        blob = serialization.to_bytes(jax.device_get(self.params))
        atomic_write_bytes(directory / PARAMS_FILE, blob)
        if training_points is not None:
            atomic_save_npz(directory / POINTS_FILE, points=np.asarray(training_points, np.float32))
        grid_sha = None
        if self.grid is not None:
            atomic_save_npz(directory / GRID_FILE, grid=np.asarray(self.grid, np.float32))
            grid_sha = hashlib.sha256((directory / GRID_FILE).read_bytes()).hexdigest()
        meta = {
            "format": "vger_jax.udf",
            "format_version": FORMAT_VERSION,
            "config": self.config.to_dict(),
            "center": np.asarray(self.center, np.float64).tolist(),
            "scale": float(self.scale),
            "params_sha256": hashlib.sha256(blob).hexdigest(),
            **({"grid_sha256": grid_sha} if grid_sha else {}),
        }
        atomic_write_json(directory / META_FILE, meta)
        return directory

    @classmethod
    def load(cls, directory: str | os.PathLike) -> UDF:
        directory = Path(directory)
        meta_path, params_path = directory / META_FILE, directory / PARAMS_FILE
        if not meta_path.is_file():
            raise UDFFormatError(f"{directory}: not a UDF folder (no {META_FILE}); write one with `vger fit`")
        try:
            meta = json.loads(meta_path.read_text())
        except json.JSONDecodeError as err:
            raise UDFFormatError(f"{meta_path}: corrupt JSON ({err})") from err
        if meta.get("format") != "vger_jax.udf":
            raise UDFFormatError(f"{meta_path}: not a vger_jax UDF file")
        if meta.get("format_version") != FORMAT_VERSION:
            raise UDFFormatError(
                f"{meta_path}: format version {meta.get('format_version')} is not the supported {FORMAT_VERSION}"
            )
        if not params_path.is_file():
            raise UDFFormatError(f"{directory}: {PARAMS_FILE} is missing")
        blob = params_path.read_bytes()
        if hashlib.sha256(blob).hexdigest() != meta["params_sha256"]:
            raise UDFFormatError(f"{params_path}: contents do not match {META_FILE} (interrupted or altered save)")
        config = UDFConfig.from_dict(meta["config"])
        _, template = init_siren(jax.random.key(0), config.hidden_layers, config.width, config.omega0, config.output)
        params = serialization.from_bytes(template, blob)
        grid = None
        if "grid_sha256" in meta:
            grid_path = directory / GRID_FILE
            if not grid_path.is_file():
                raise UDFFormatError(f"{directory}: {GRID_FILE} is missing")
            if hashlib.sha256(grid_path.read_bytes()).hexdigest() != meta["grid_sha256"]:
                raise UDFFormatError(f"{grid_path}: contents do not match {META_FILE} (interrupted or altered save)")
            with np.load(grid_path) as data:
                grid = jnp.asarray(data["grid"], jnp.float32)
        return cls(
            params=jax.tree.map(jnp.asarray, params),
            center=jnp.asarray(meta["center"], jnp.float32),
            scale=jnp.asarray(meta["scale"], jnp.float32),
            config=config,
            grid=grid,
        )


def init_udf(key: jax.Array, config: UDFConfig | None = None) -> UDF:
    """An untrained UDF (reference SIREN initialisation) in the identity frame: for benchmarks
    and tests that need the network's cost, not a fitted field."""
    config = (config or UDFConfig()).resolved_for(None)  # no cloud: grid_guard_lower "by_views" -> interpolated
    _, params = init_siren(key, config.hidden_layers, config.width, config.omega0, config.output)
    return UDF(params=params, center=jnp.zeros(3, jnp.float32), scale=jnp.ones((), jnp.float32), config=config)


def load_training_points(directory: str | Path) -> np.ndarray:
    """The training points (N, 3), user units, saved beside a UDF."""
    path = Path(directory) / POINTS_FILE
    if not path.is_file():
        raise UDFFormatError(f"{directory}: {POINTS_FILE} is missing")
    with np.load(path) as data:
        return np.asarray(data["points"])


def load_udf_and_points(directory: str | Path) -> tuple[UDF, np.ndarray | None]:
    """(UDF, training points (N, 3) or None when the folder has none) of a ``vger fit`` folder."""
    udf = UDF.load(directory)
    try:
        points = load_training_points(directory)
    except (UDFFormatError, FileNotFoundError):
        points = None
    return udf, points
