"""One process per run folder: a second writer fails at once, a killed holder does not block."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from vger_jax.cloud import PointCloud, save_cloud
from vger_jax.layout import LOCK_FILE
from vger_jax.storage import RunFolderBusy, run_folder_lock

# The holder must show itself (lock file with its pid) within this; it is a bare Python start.
START_TIMEOUT_S = 120.0


def _wait_for_holder(path, proc) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if path.is_file() and f"pid={proc.pid}" in path.read_text():
            return
        if proc.poll() is not None:
            raise AssertionError(f"the holder exited early: {proc.communicate()}")
        time.sleep(0.05)
    raise AssertionError("the holder did not take the lock in time")


def test_second_lock_fails_at_once_naming_folder_and_pid(tmp_path):
    folder = tmp_path / "run"
    with run_folder_lock(folder, command="vger fit x") as locked:
        assert locked == folder and (folder / LOCK_FILE).is_file()
        with pytest.raises(RunFolderBusy) as err, run_folder_lock(folder):
            pass
        assert str(folder) in str(err.value) and f"process {os.getpid()} (vger fit x)" in str(err.value)
        assert isinstance(err.value, FileExistsError)  # the CLI's clean exit 2
        (folder / "result.txt").write_text("done")
    assert sorted(p.name for p in folder.iterdir()) == ["result.txt"]  # the lock file is gone
    with run_folder_lock(folder):  # free again
        pass


def test_a_folder_created_for_nothing_is_removed_and_a_file_is_refused(tmp_path):
    folder = tmp_path / "new" / "run"
    with pytest.raises(RuntimeError), run_folder_lock(folder):
        raise RuntimeError("failed before writing anything")
    assert not folder.exists()
    (tmp_path / "file").write_text("x")
    with pytest.raises(FileExistsError, match="not a folder"), run_folder_lock(tmp_path / "file"):
        pass


def test_a_lock_left_by_a_killed_process_does_not_block(tmp_path):
    folder = tmp_path / "run"
    code = (
        "import sys, time; from vger_jax.storage import run_folder_lock\n"
        "with run_folder_lock(sys.argv[1], command='holder'):\n    time.sleep(600)\n"
    )
    holder = subprocess.Popen([sys.executable, "-c", code, str(folder)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        _wait_for_holder(folder / LOCK_FILE, holder)
        with pytest.raises(RunFolderBusy, match=f"process {holder.pid} \\(holder\\)"), run_folder_lock(folder):
            pass
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.communicate()
    assert (folder / LOCK_FILE).is_file()  # left behind by the killed holder ...
    with run_folder_lock(folder):  # ... and no obstacle
        pass


@pytest.mark.slow
def test_two_concurrent_fits_into_one_folder(tmp_path):
    v = np.random.default_rng(0).normal(size=(300, 3))
    cloud = tmp_path / "tiny.ply"
    save_cloud(cloud, PointCloud((0.5 * v / np.linalg.norm(v, axis=1, keepdims=True)).astype(np.float32)))
    out = tmp_path / "run"

    def fit(seed: int) -> subprocess.Popen:
        return subprocess.Popen(
            [
                sys.executable,
                "-m",
                "vger_jax.cli",
                "fit",
                str(cloud),
                "--out",
                str(out),
                "--steps",
                "60",
                "--n-points",
                "300",
                "--seed",
                str(seed),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )

    first = fit(1)
    try:
        _wait_for_holder(out / LOCK_FILE, first)
        second = fit(0)
        _, err = second.communicate(timeout=300)
        still_running = first.poll() is None
    finally:
        first_out, first_err = first.communicate(timeout=600)
    assert still_running, "the first fit finished before the second started; the test proved nothing"
    assert second.returncode == 2, err
    assert str(out) in err and f"in use by process {first.pid}" in err
    assert first.returncode == 0, first_err
    udf = json.loads((out / "udf.json").read_text())
    metrics = json.loads((out / "metrics.json").read_text())
    assert udf["config"]["seed"] == metrics["config"]["seed"] == 1
    assert not (out / LOCK_FILE).exists()
