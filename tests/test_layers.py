"""The layers hold: stage packages import no presentation, host side, commands or pipeline, and
no two vger_jax sub-packages import each other (directly or round a longer cycle).

Reads every module's import statements with ``ast`` (module level and inside functions), so
an import hidden in a function counts the same as one at the top.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "vger_jax"
# The stage packages (and modules): pure functions over pytrees and frozen configs.
STAGES = ("cloud", "udf", "policy", "arm", "uncertainty", "metrics", "sweep", "parallel", "numerics")
# What a stage never imports.
BANNED = ("vger_jax.viz", "matplotlib", "vger_jax.host", "vger_jax.commands", "vger_jax.pipeline", "vger_jax.cli")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, name: str | None = None) -> list[tuple[int, str]]:
    """(line, imported module) for every import statement in the file (module ``name``,
    default: its place under vger_jax), relative ones resolved."""
    me = (name or _module_name(path)).split(".")
    package = me if path.name == "__init__.py" else me[:-1]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            module = ".".join(base + ([node.module] if node.module else []))
            out.append((node.lineno, module))
            # ``from vger_jax import viz`` imports the sub-package vger_jax.viz (a name that is
            # not a module adds a harmless entry of the same sub-package)
            if module.split(".")[0] == "vger_jax":
                out += [(node.lineno, f"{module}.{alias.name}") for alias in node.names]
    return out


def _unit(module: str) -> str | None:
    """The sub-package (or top-level module) of vger_jax a module belongs to."""
    parts = module.split(".")
    if parts[0] != "vger_jax" or len(parts) < 2:
        return None
    return parts[1]


def _all_imports():
    for path in sorted(ROOT.rglob("*.py")):
        yield path, _module_name(path), _imports(path)


def test_the_analysis_sees_function_level_and_relative_imports(tmp_path):
    code = "import os\nfrom . import sibling\n\ndef f():\n    from vger_jax.viz import figures\n    import matplotlib.pyplot\n"
    path = tmp_path / "probe.py"
    path.write_text(code)
    found = {m for _, m in _imports(path, "vger_jax.policy.probe")}
    assert {"os", "vger_jax.policy.sibling", "vger_jax.viz", "matplotlib.pyplot"} <= found


def test_stage_packages_import_no_presentation_host_commands_or_pipeline():
    bad = [
        f"{path.relative_to(ROOT.parent)}:{line}: imports {module}"
        for path, name, imports in _all_imports()
        if _unit(name) in STAGES
        for line, module in imports
        if module.startswith(BANNED)
    ]
    assert not bad, "stage packages must not import these:\n" + "\n".join(bad)


def _package_graph() -> dict[str, dict[str, list[str]]]:
    """unit -> imported unit -> where (file:line), for vger_jax's sub-packages and modules."""
    graph: dict[str, dict[str, list[str]]] = defaultdict(lambda: defaultdict(list))
    for path, name, imports in _all_imports():
        me = _unit(name)
        for line, module in imports:
            other = _unit(module)
            if me and other and other != me:
                graph[me][other].append(f"{path.relative_to(ROOT.parent)}:{line}")
    return graph


def _cycles(graph) -> list[list[str]]:
    """The strongly connected components with more than one member (Tarjan)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, {}):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_cycle_finder_finds_long_cycles():
    graph = {"a": {"b": []}, "b": {"c": []}, "c": {"a": []}, "d": {"a": []}}
    assert _cycles(graph) == [["a", "b", "c"]]
    assert _cycles({"a": {"b": []}, "b": {}}) == []


def test_no_import_cycle_between_subpackages():
    graph = _package_graph()
    cycles = _cycles(graph)
    lines = []
    for component in cycles:
        lines.append("cycle: " + " <-> ".join(component))
        for a in component:
            for b, where in graph[a].items():
                if b in component:
                    lines.append(f"  {a} -> {b}: {', '.join(where[:3])}")
    assert not cycles, "\n".join(lines)


@pytest.mark.parametrize(
    "old, new", sorted(__import__("vger_jax._deprecated", fromlist=["MOVED_MODULES"]).MOVED_MODULES.items())
)
def test_moved_modules_leave_no_file_behind(old, new):
    """A moved module's old name is answered by the deprecation finder, not by a file (so git
    sees the move as a rename, and the old name adds no import edge)."""
    old_path = ROOT.parent.joinpath(*old.split("."))
    assert not old_path.with_suffix(".py").exists() and not old_path.is_dir()
    new_path = ROOT.parent.joinpath(*new.split("."))
    assert new_path.with_suffix(".py").is_file() or (new_path / "__init__.py").is_file()


def test_open3d_is_imported_only_through_the_libusb_loader():
    """open3d's Linux wheels link libusb-1.0, which a fresh machine lacks: ``_env.import_open3d``
    loads the copy the libusb-package wheel ships first. A plain ``import open3d`` anywhere else
    fails there (the viewer's iso-surface did: ImportError libusb-1.0.so.0)."""
    direct = [
        f"{path.relative_to(ROOT.parent)}:{line}"
        for path, name, imports in _all_imports()
        if name != "vger_jax._env"
        for line, module in imports
        if module == "open3d" or module.startswith("open3d.")
    ]
    assert direct == [], direct
