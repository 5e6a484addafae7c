"""Sweep grids: parsing ``name=v1,v2`` strings, checking names and values against the config
dataclasses, expanding the Cartesian product (× seeds) into runs, and grouping the runs that
share shapes.

Each sweep kind has a ``SweepSpace``: the names it accepts, which of them are *array-valued*
(traced: any number of values share one compiled program) and which are *static* (they change
shapes or the program: every distinct combination of them is a group of its own, compiled
separately), and the type of each name, read from the dataclass field it belongs to.
"""

from __future__ import annotations

import dataclasses
import itertools
import numbers
import types
import typing
from collections.abc import Iterable, Mapping, Sequence
from typing import Any, Literal


class SweepGridError(ValueError):
    """A grid that names an unknown setting, repeats one, or gives a value of the wrong type."""


@dataclasses.dataclass(frozen=True)
class SweepSpace:
    """What a sweep kind accepts.

    kind: "udf" or "policy"; array_names: settings traced through one compile; static_names:
    settings that change shapes or the program (grouped, one compile per group); types: the
    type hint of each name; not_sweepable: names of the dataclasses that are refused, with why.
    """

    kind: str
    array_names: tuple[str, ...]
    static_names: tuple[str, ...]
    types: Mapping[str, Any]
    not_sweepable: Mapping[str, str]

    @property
    def names(self) -> tuple[str, ...]:
        return self.array_names + self.static_names

    def describe(self) -> str:
        return (
            f"array-valued (one compile): {', '.join(self.array_names)}; "
            f"shape-changing (one compile per value): {', '.join(self.static_names)}"
        )


def field_types(*classes: type) -> dict[str, Any]:
    """{field name: resolved type hint} of dataclasses (later classes win on a clash)."""
    out: dict[str, Any] = {}
    for cls in classes:
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            out[f.name] = hints[f.name]
    return out


# ---------------------------------------------------------------------------- parsing


def parse_grid(entries: Iterable[str], space: SweepSpace) -> dict[str, list]:
    """``["sigma_max=0.05,0.1", "omega0=15,25"]`` -> {"sigma_max": [0.05, 0.1], "omega0": [15.0, 25.0]}.

    Each entry is ``name=v1,v2,...``; names and values are checked by ``validate_grid``.
    """
    raw: dict[str, list] = {}
    for entry in entries:
        if not isinstance(entry, str) or "=" not in entry:
            raise SweepGridError(
                f"grid entry {entry!r} is not of the form name=v1,v2,... "
                f"(valid names for a {space.kind} sweep: {', '.join(space.names)})"
            )
        name, _, values = entry.partition("=")
        name = name.strip().replace("-", "_")
        if name in raw:
            raise SweepGridError(f"grid names {name!r} twice; give all its values in one entry: {name}=v1,v2")
        items = [v.strip() for v in values.split(",")]
        if not values.strip() or any(not v for v in items):
            raise SweepGridError(f"grid entry {entry!r} has an empty value; write {name}=v1,v2,...")
        raw[name] = items
    return validate_grid(raw, space)


def validate_grid(grid: Mapping[str, Sequence[Any]], space: SweepSpace) -> dict[str, list]:
    """Checks names against ``space`` and converts every value to its field's type.

    Returns a new dict in the given order with typed values. Raises ``SweepGridError`` naming
    the problem and listing the valid names.
    """
    out: dict[str, list] = {}
    for name, values in grid.items():
        key = str(name).replace("-", "_")
        if key in space.not_sweepable:
            raise SweepGridError(f"{key!r} cannot be swept: {space.not_sweepable[key]}")
        if key not in space.types or key not in space.names:
            raise SweepGridError(
                f"unknown {space.kind} sweep setting {name!r}; valid names: "
                f"{', '.join(sorted(space.names))} ({space.describe()})"
            )
        if key in out:
            raise SweepGridError(f"grid names {key!r} twice")
        if isinstance(values, (str, bytes)) or not isinstance(values, Sequence):
            values = [values]
        if len(values) == 0:
            raise SweepGridError(f"grid setting {key!r} has no values")
        typed = [coerce(key, v, space.types[key]) for v in values]
        if len(set(map(repr, typed))) != len(typed):
            raise SweepGridError(f"grid setting {key!r} repeats a value: {typed}")
        out[key] = typed
    return out


def coerce(name: str, value: Any, hint: Any) -> Any:
    """``value`` (a string from the command line, or a Python value) as type ``hint``."""
    options = _union_members(hint)
    if type(None) in options and (value is None or (isinstance(value, str) and value.lower() in ("none", "null"))):
        return None
    errors = []
    for option in (o for o in options if o is not type(None)):
        try:
            return _coerce_one(value, option)
        except (TypeError, ValueError) as err:
            errors.append(str(err))
    raise SweepGridError(f"grid setting {name!r}: cannot use {value!r} ({'; '.join(errors)})")


def _union_members(hint: Any) -> tuple:
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return typing.get_args(hint)
    return (hint,)


def _coerce_one(value: Any, hint: Any) -> Any:
    if typing.get_origin(hint) is Literal:
        allowed = typing.get_args(hint)
        if value not in allowed:
            raise ValueError(f"choose one of {list(allowed)}")
        return value
    if hint is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false", "1", "0"):
            return value.lower() in ("true", "1")
        raise ValueError("expected true or false")
    if hint is int:
        if isinstance(value, bool):
            raise ValueError("expected an integer")
        if isinstance(value, numbers.Integral):
            return int(value)
        if isinstance(value, float) and value.is_integer():
            return int(value)
        if isinstance(value, str):
            return int(value)  # "1.5" and "1e3" raise: an integer setting takes integers
        raise ValueError("expected an integer")
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (numbers.Real, str)):
            raise ValueError("expected a number")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ValueError("expected a string")
        return value
    raise TypeError(f"unsupported type {hint}")


# ---------------------------------------------------------------------------- runs and groups


@dataclasses.dataclass(frozen=True)
class Run:
    """One point of the grid with one seed. values: {name: value} of the grid's settings."""

    index: int
    values: Mapping[str, Any]
    seed: int

    def label(self) -> str:
        parts = [f"{k}={_fmt(v)}" for k, v in self.values.items()]
        return ", ".join(parts + [f"seed={self.seed}"])


def _fmt(v: Any) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def expand_runs(grid: Mapping[str, Sequence[Any]], seeds: Sequence[int]) -> list[Run]:
    """The Cartesian product of the grid in its order, seeds innermost."""
    if not seeds:
        raise SweepGridError("a sweep needs at least one seed")
    names = list(grid)
    runs = []
    for combo in itertools.product(*(grid[n] for n in names)):
        for seed in seeds:
            runs.append(Run(len(runs), dict(zip(names, combo)), int(seed)))
    return runs


def seed_list(seeds: int, base_seed: int = 0) -> list[int]:
    """``seeds`` consecutive seeds from ``base_seed``."""
    if not isinstance(seeds, int) or isinstance(seeds, bool) or seeds < 1:
        raise SweepGridError(f"seeds must be a positive integer, got {seeds!r}")
    return [base_seed + i for i in range(seeds)]


def group_runs(runs: Sequence[Run], key_of) -> list[tuple[Any, list[Run]]]:
    """Runs grouped by ``key_of(run)`` (hashable), in order of first appearance."""
    groups: dict[Any, list[Run]] = {}
    for run in runs:
        groups.setdefault(key_of(run), []).append(run)
    return list(groups.items())


def varying_axes(grid: Mapping[str, Sequence[Any]]) -> list[str]:
    """Names of the grid with more than one value (the axes of a table or plot)."""
    return [k for k, v in grid.items() if len(v) > 1]
