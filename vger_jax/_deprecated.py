"""Old import paths that keep working, with a ``DeprecationWarning`` naming the new place.

Two kinds:

* a module that moved (``MOVED_MODULES``): the old name has no file; ``install()`` (run by
  ``vger_jax/__init__``) puts a finder on ``sys.meta_path`` that answers an import of the old
  name with a module whose every attribute comes, with the warning, from the new module;
* a name that left a package: the package sets ``__getattr__ = forward(__name__, {new: names})``.

The new module is imported by name only when an old name is used, so a shim adds no import
edge between packages (``tests/test_layers.py`` reads the import statements).
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import warnings
from collections.abc import Callable, Iterable, Mapping

MOVED_MODULES = {
    "vger_jax.udf.command": "vger_jax.commands.fit",
    "vger_jax.policy.command": "vger_jax.commands.rollout",
    "vger_jax.arm.command": "vger_jax.commands.arm",
    "vger_jax.sweep.command": "vger_jax.commands.sweep",
    "vger_jax.uncertainty.hallucination": "vger_jax.host.hallucination",
    "vger_jax.scenes.benchmark": "vger_jax.evaluation.scene_suite",
}


def forward(old: str, moved: Mapping[str, Iterable[str] | None]) -> Callable[[str], object]:
    """A module ``__getattr__`` for module ``old``: each name listed under a new module in
    ``moved`` (every public name of it, for None) resolves from there, with a warning."""
    tables = [(new, None if names is None else frozenset(names)) for new, names in moved.items()]

    def __getattr__(name: str):
        for new, names in tables:
            if names is None and name.startswith("__"):
                continue
            if names is None or name in names:
                try:
                    value = getattr(importlib.import_module(new), name)
                except AttributeError:
                    if names is None:
                        continue
                    raise
                warnings.warn(
                    f"{old}.{name} has moved to {new}.{name}; import it from {new}", DeprecationWarning, stacklevel=2
                )
                return value
        raise AttributeError(f"module {old!r} has no attribute {name!r}")

    return __getattr__


class _MovedModules(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    def find_spec(self, fullname, path=None, target=None):
        if fullname in MOVED_MODULES:
            return importlib.util.spec_from_loader(fullname, self)
        return None

    def exec_module(self, module) -> None:
        new = MOVED_MODULES[module.__name__]
        module.__doc__ = f"Deprecated: moved to ``{new}``; its names resolve from there, with a warning."
        module.__getattr__ = forward(module.__name__, {new: None})  # type: ignore[attr-defined]


def install() -> None:
    """Makes the old module names of ``MOVED_MODULES`` importable (idempotent)."""
    if not any(isinstance(finder, _MovedModules) for finder in sys.meta_path):
        sys.meta_path.insert(0, _MovedModules())
