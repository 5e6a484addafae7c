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
    for name in (
        "udf.json",
        "udf_params.msgpack",
        "training_points.npz",
        "metrics.json",
        "fit.png",
        "checkpoint/meta.json",
    ):
        assert (out / name).is_file(), name
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["steps"] == 20 and len(metrics["loss_curve"]["loss"]) == 20
    assert metrics["synthetic"] is False
    assert {"training_distribution", "uniform_box"} <= set(metrics["accuracy"])
    assert (out / "fit.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "fitted UDF" in (printed := capsys.readouterr().out)
    assert "field safety against the full cloud" in printed and metrics["report"]["safety"]["truth"] == "cloud"
    from vger_jax.tracking import read_history

    history = read_history(out / "history.csv")  # one row per step, the loss terms
    assert history["step"].tolist() == list(range(1, 21))
    np.testing.assert_allclose(history["loss"], metrics["loss_curve"]["loss"], rtol=1e-6)
    # the same command again resumes at the end: same field, no error, no duplicated rows
    assert main(["fit", str(tiny_cloud), "--out", str(out), *TINY_FLAGS]) == 0
    assert read_history(out / "history.csv")["step"].tolist() == list(range(1, 21))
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


def test_rollout_guidance_choice_is_recorded(tiny_cloud, tmp_path, capsys):
    """`vger rollout --guidance none` and the default (geodesic) on a tiny fit: the metrics say
    which ran, and the closest approach to the cloud is reported."""
    udf = tmp_path / "udf"
    assert main(["fit", str(tiny_cloud), "--out", str(udf), *TINY_FLAGS]) == 0
    common = [
        "rollout",
        str(udf),
        "--goal",
        "1.0",
        "0.0",
        "0.0",
        "--start",
        "-1.0",
        "0.1",
        "0.0",
        "--steps",
        "30",
        "--integrator",
        "euler",
    ]
    assert main([*common, "--out", str(tmp_path / "paper"), "--guidance", "none"]) == 0
    assert main([*common, "--out", str(tmp_path / "guided"), "--guidance-resolution", "16"]) == 0
    both = ["--guidance-resolution", "16", "--guidance-metric", "both"]
    assert main([*common, "--out", str(tmp_path / "guided_both"), *both]) == 0
    paper = json.loads((tmp_path / "paper" / "rollout_metrics.json").read_text())
    guided = json.loads((tmp_path / "guided" / "rollout_metrics.json").read_text())
    guided_both = json.loads((tmp_path / "guided_both" / "rollout_metrics.json").read_text())
    assert paper["policy"]["guidance"] == "none" and guided["policy"]["guidance"] == "geodesic"
    assert paper["policy"]["metric_sides"] == "both" and guided["policy"]["metric_sides"] == "approach"
    assert guided_both["policy"]["metric_sides"] == "both"
    assert guided_both["policy"]["guidance_config"]["metric_sides"] == "both"
    assert guided["policy"]["grid_resolution"] == [16, 16, 16] and guided["policy"]["frame"] == "field"
    for m in (paper, guided):
        assert m["summary"]["closest_cloud_approach"] >= 0
    printed = capsys.readouterr().out
    assert "paper metric policy" in printed and "geodesic-guided" in printed


def test_unreachable_goal_is_a_clean_error(tmp_path, capsys, monkeypatch):
    """A goal inside an obstacle under the guided policy: exit code 2 and the error's message."""
    from vger_jax.commands import rollout as command
    from vger_jax.policy import sphere

    d = np.random.default_rng(0).normal(size=(200, 3))
    monkeypatch.setattr(
        command,
        "_load_udf",
        lambda udf_dir: (sphere([0.0, 0.0, 0.0], 0.3), 0.3 * d / np.linalg.norm(d, axis=1, keepdims=True)),
    )
    argv = [
        "rollout",
        str(tmp_path / "udf"),
        "--goal",
        "0.0",
        "0.0",
        "0.1",
        "--start",
        "-1.0",
        "0.1",
        "0.0",
        "--out",
        str(tmp_path / "run"),
        "--steps",
        "10",
    ]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("vger: error:") and "goal" in err and "Traceback" not in err
    assert not (tmp_path / "run" / "rollout_metrics.json").exists()


def test_fit_tensorboard_writes_event_files_and_a_missing_package_is_a_clear_error(
    tiny_cloud, tmp_path, capsys, monkeypatch
):
    pytest.importorskip("tensorboardX")
    logdir = tmp_path / "tb"
    assert (
        main(
            [
                "fit",
                str(tiny_cloud),
                "--out",
                str(tmp_path / "run"),
                "--steps",
                "10",
                "--n-points",
                "300",
                "--tensorboard",
                str(logdir),
            ]
        )
        == 0
    )
    events = list(logdir.glob("events.out.tfevents.*"))
    assert events and b"fit/loss" in events[0].read_bytes()  # the loss terms went through the progress hook
    monkeypatch.setitem(sys.modules, "tensorboardX", None)  # as if not installed
    assert (
        main(
            [
                "fit",
                str(tiny_cloud),
                "--out",
                str(tmp_path / "run2"),
                "--steps",
                "10",
                "--n-points",
                "300",
                "--tensorboard",
                str(logdir),
            ]
        )
        == 2
    )
    assert "pip install tensorboardX" in capsys.readouterr().err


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
