"""The `vger` command line on tiny inputs: outputs, help, exit codes, nothing partial on error."""

import json
import subprocess
import sys

import numpy as np
import pytest

from vger_jax.cli import main
from vger_jax.cloud import PointCloud, save_cloud

TINY_FLAGS = ["--steps", "20", "--n-points", "300"]


@pytest.fixture
def tiny_cloud(tmp_path):
    v = np.random.default_rng(0).normal(size=(300, 3))
    path = tmp_path / "tiny.ply"
    save_cloud(path, PointCloud((0.5 * v / np.linalg.norm(v, axis=1, keepdims=True)).astype(np.float32)))
    return path


def test_fit_writes_udf_metrics_and_figure(tiny_cloud, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["fit", str(tiny_cloud), "--out", str(out), *TINY_FLAGS]) == 0
    for name in ("udf.json", "udf_params.msgpack", "training_points.npz", "metrics.json", "fit.png",
                 "checkpoint/meta.json"):
        assert (out / name).is_file(), name
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["steps"] == 20 and len(metrics["loss_curve"]["loss"]) == 20
    assert metrics["synthetic"] is False
    assert {"training_distribution", "uniform_box"} <= set(metrics["accuracy"])
    assert (out / "fit.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "fitted UDF" in capsys.readouterr().out
    # the same command again resumes at the end: same field, no error
    assert main(["fit", str(tiny_cloud), "--out", str(out), *TINY_FLAGS]) == 0
    # a different run into the same folder is refused
    assert main(["fit", str(tiny_cloud), "--out", str(out), *TINY_FLAGS, "--seed", "3"]) == 2
    assert "different run" in capsys.readouterr().err


@pytest.mark.parametrize("content, message", [(None, "tiny.xyz"), (b"", "tiny.xyz"), (b"1 2\n3 4 x\n", "tiny.xyz")])
def test_fit_on_bad_cloud_exits_non_zero_and_writes_nothing(tmp_path, capsys, content, message):
    path = tmp_path / "tiny.xyz"
    if content is not None:
        path.write_bytes(content)
    out = tmp_path / "run"
    assert main(["fit", str(path), "--out", str(out), *TINY_FLAGS]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_fit_refuses_a_folder_of_other_files(tiny_cloud, tmp_path, capsys):
    out = tmp_path / "busy"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert main(["fit", str(tiny_cloud), "--out", str(out), *TINY_FLAGS]) == 2
    assert "not a `vger fit` run" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_help_lists_commands_and_flags():
    top = subprocess.run([sys.executable, "-m", "vger_jax.cli", "--help"], capture_output=True, text=True)
    assert top.returncode == 0 and "fit" in top.stdout and "demo" in top.stdout
    sub = subprocess.run([sys.executable, "-m", "vger_jax.cli", "fit", "--help"], capture_output=True, text=True)
    assert sub.returncode == 0
    for flag in ("--out", "--preset", "--steps", "--seed", "CLOUD"):
        assert flag in sub.stdout, flag


def test_unknown_flag_exits_non_zero(capsys):
    assert main(["fit", "x.ply", "--out", "o", "--no-such-flag"]) != 0


def test_export_help_names_its_kinds_and_bad_requests_exit_2(tmp_path, capsys):
    sub = subprocess.run([sys.executable, "-m", "vger_jax.cli", "export", "--help"], capture_output=True, text=True)
    assert sub.returncode == 0
    for word in ("mesh", "transforms", "scene", "--out", "--level", "--resolution"):
        assert word in sub.stdout, word
    assert main(["export", "mesh", str(tmp_path)]) == 2
    assert "needs --out" in capsys.readouterr().err
    assert main(["export", "scene", str(tmp_path / "missing")]) == 2
    assert "no such folder" in capsys.readouterr().err
    assert main(["export", "scene", str(tmp_path), "--out", str(tmp_path / "scene.html")]) == 2
    assert ".viser" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # nothing written
