"""Typed and logged: py.typed ships, library code never prints (it logs through the
``vger_jax`` logger), and the CLI's -v/-q decide what is shown."""

import ast
import logging
from pathlib import Path

import pytest

import vger_jax
from vger_jax import cli

PACKAGE = Path(vger_jax.__file__).parent


def test_py_typed_ships_with_the_package():
    assert (PACKAGE / "py.typed").is_file()


def test_no_print_call_remains_in_library_code():
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if path == PACKAGE / "cli.py":
            continue  # the CLI prints the summaries the commands return
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "print":
                found.append(f"{path.relative_to(PACKAGE)}:{node.lineno}")
    assert found == [], f"print( in library code (use logging.getLogger(__name__)): {found}"


def _hello() -> None:
    """Logs one line of each level (a test command)."""
    log = logging.getLogger("vger_jax.test_logging")
    log.debug("debug line")
    log.info("info line")
    log.warning("warning line")


@pytest.mark.parametrize(
    "flags, shown, hidden",
    [
        ([], ["info line"], ["debug line"]),
        (["-q"], [], ["info line", "debug line"]),
        (["--quiet", "AFTER"], [], ["info line", "debug line"]),
        (["-v"], ["info line", "debug line"], []),
    ],
)
def test_the_cli_attaches_the_handler_and_takes_verbose_and_quiet(monkeypatch, capsys, flags, shown, hidden):
    monkeypatch.setitem(cli.COMMANDS, "hello", _hello)
    before = [f for f in flags if f != "AFTER"] if "AFTER" not in flags else []
    after = [f for f in flags if f != "AFTER"] if "AFTER" in flags else []
    try:
        assert cli.main([*before, "hello", *after]) == 0
        captured = capsys.readouterr()
    finally:
        cli.configure_logging()  # back to the default level for the other tests
    for line in shown:
        assert line in captured.out
    for line in hidden:
        assert line not in captured.out and line not in captured.err
    # warnings are shown at every level, on stderr, message only
    assert "warning line\n" in captured.err and "warning line" not in captured.out
    assert "WARNING" not in captured.err
