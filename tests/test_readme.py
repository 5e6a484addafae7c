"""The README's two commands are the project's contract with a new user and with CI."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```(?:bash|sh)\n(.*?)```", text, flags=re.S)
    return [b.strip() for b in blocks[:2]]


def test_readme_opens_with_demo_and_test_commands():
    demo, tests = readme_commands()
    assert "pip install" in demo and "vger demo" in demo
    assert "pip install" in tests and "pytest" in tests


def test_ci_runs_the_readme_test_command_verbatim():
    _, tests = readme_commands()
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert tests in ci, f".ci/run must contain the README's test command: {tests!r}"


def readme_cli_examples() -> list[str]:
    """The `vger ...` lines of the README's command-line example block (comments stripped)."""
    text = (ROOT / "README.md").read_text()
    section = text.split("## Command line", 1)[1].split("\n## ", 1)[0]
    block = re.findall(r"```bash\n(.*?)```", section, flags=re.S)[0]
    return [line.split("  #", 1)[0].strip() for line in block.splitlines() if line.startswith("vger ")]


def test_every_cli_command_has_an_example():
    from vger_jax.cli import COMMANDS

    examples = {line.split()[1] for line in readme_cli_examples()}
    assert examples == set(COMMANDS), f"README examples cover {sorted(examples)}, the CLI has {sorted(COMMANDS)}"


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_readme_cli_examples_run(tmp_path):
    """Runs every example in order in a fresh folder (later ones use earlier ones' output);
    `vger view` is started, its page fetched, and stopped with Ctrl-C."""
    import os
    import shlex
    import shutil
    import signal
    import subprocess
    import sys
    import time
    import urllib.request

    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    # `vger arm --model my_arm.xml`: a user's MJCF by path; here a copy of the shipped UR5e.
    shutil.copy(ROOT / "vger_jax" / "arm" / "models" / "ur5e.xml", tmp_path / "my_arm.xml")
    for line in readme_cli_examples():
        args = shlex.split(line)[1:]
        command = [sys.executable, "-m", "vger_jax.cli", *args]
        if args[0] != "view":
            done = subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
            assert done.returncode == 0, f"{line}\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
            continue
        port = _free_port()
        args[args.index("--port") + 1] = str(port)
        server = subprocess.Popen(
            [sys.executable, "-m", "vger_jax.cli", *args],
            cwd=tmp_path,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        try:
            deadline, page = time.monotonic() + 120, None
            while time.monotonic() < deadline and server.poll() is None:
                try:
                    page = urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=5).read().decode()
                    break
                except OSError:
                    time.sleep(0.5)
            assert page is not None and "<html" in page.lower(), f"{line}: no page (exit {server.poll()})"
        finally:
            server.send_signal(signal.SIGINT)
            output = server.communicate(timeout=60)[0]
        assert server.returncode in (0, 130), f"{line}: exit {server.returncode}\n{output[-3000:]}"
