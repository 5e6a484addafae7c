"""experiments/gpu_all.py: parts write their JSON, a failing part is recorded and the others
still run, the table and the ratios come from the records; the JAX parts run on the CPU with
tiny configs (--quick). The torch parts are covered by test_benchmarks_reference.py."""

from __future__ import annotations

import json
import sys
import tarfile
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "experiments"))
import gpu_all  # noqa: E402


def test_card_detection_and_limit():
    assert gpu_all.detect_card("NVIDIA H100 80GB HBM3") == "H100 SXM"
    assert gpu_all.detect_card("NVIDIA H100 PCIe") == "H100 PCIe"
    assert gpu_all.detect_card("NVIDIA H100 NVL") == "H100 NVL"
    assert gpu_all.detect_card("NVIDIA H200") == "H200"
    assert gpu_all.detect_card("cpu") is None
    lim = gpu_all.flop_limit(66.9)
    # 66.9 TFLOP/s over ~531 kFLOP per state-step
    assert lim["state_steps_per_s_limit_excluding_trig"] == pytest.approx(
        66.9e12 / lim["flops_per_state_step_excluding_trig"]
    )
    assert 1.2e8 < lim["state_steps_per_s_limit_excluding_trig"] < 1.3e8
    assert lim["state_steps_per_s_limit_with_trig"] < lim["state_steps_per_s_limit_excluding_trig"]


def test_failures_are_recorded_and_the_run_goes_on(tmp_path):
    open3d_before = "open3d" in sys.modules  # --inline shares this process with the tests before it
    records = gpu_all.main(
        [
            "--quick",
            "--inline",
            "--out",
            str(tmp_path),
            "--part",
            "selftest_error",
            "env",
            "guidance",
            "no_such_part",
            "env.no_such_flags",
            "--bundle",
            str(tmp_path / "b.tar.gz"),
        ]
    )
    status = {r["part"]: r["status"] for r in records}
    assert status["selftest_error"] == "error" and status["env"] == "ok"
    assert status["no_such_part"] == "error" and status["env.no_such_flags"] == "error"
    assert status["guidance"] in ("ok", "skipped")
    saved = json.loads((tmp_path / "selftest_error.json").read_text())
    assert "fails on purpose" in saved["error"] and "Traceback" in saved["traceback"]
    env = json.loads((tmp_path / "env.json").read_text())
    assert env["policy_flop_limit"]["flops_per_state_step_excluding_trig"] > 5e5
    if not open3d_before:  # otherwise an earlier test loaded it and the record cannot tell
        assert env["open3d_imported"] is False
    with tarfile.open(tmp_path / "b.tar.gz") as tar:
        assert {"env.json", "selftest_error.json", "gpu_all_table.md"} <= set(tar.getnames())
    assert "| selftest_error | error |" in (tmp_path / "gpu_all_table.md").read_text()


def test_a_part_in_its_own_process(tmp_path):
    rec = gpu_all.run_subprocess("env", tmp_path, quick=True, timeout_s=120)
    assert rec["status"] == "ok" and (tmp_path / "env.json").is_file()


def test_table_from_folders_of_several_calls(tmp_path):
    a, b = tmp_path / "call1", tmp_path / "call2"
    a.mkdir(), b.mkdir()
    ours = {
        "part": "policy_ours",
        "status": "ok",
        "rows": [{"variant": "fused highest", "batch": 64, "state_steps_per_s": 6e6}],
    }
    (a / "policy_ours.json").write_text(json.dumps(ours))
    (a / "policy_torch.json").write_text(json.dumps({"part": "policy_torch", "status": "skipped", "reason": "budget"}))
    torch_ok = {
        "part": "policy_torch",
        "status": "ok",
        "rows": [{"variant": "eager highest", "batch": 64, "state_steps_per_s": 2e6}],
    }
    (b / "policy_torch.json").write_text(json.dumps(torch_ok))  # the later call's record wins
    (b / "notes.json").write_text(json.dumps({"something": "else"}))  # not a part record: ignored
    records = gpu_all.main(["--table-from", str(a), str(b), "--out", str(tmp_path / "t")])
    assert [r["part"] for r in records] == ["policy_ours", "policy_torch"]
    text = (tmp_path / "t" / "gpu_all_table.md").read_text()
    assert "B=64" in text and "3.00x" in text and "skipped" not in text
    with pytest.raises(SystemExit, match="no part JSON"):
        gpu_all.main(["--table-from", str(tmp_path / "t"), "--out", str(tmp_path / "u")])


def test_udf_diagnostic_parts_run_on_the_cpu(tmp_path):
    records = gpu_all.main(["--quick", "--inline", "--out", str(tmp_path), "--part", "udf_anatomy", "udf_paper_grid"])
    for r in records:
        assert r["status"] == "ok", r.get("error")
    anatomy = json.loads((tmp_path / "udf_anatomy.json").read_text())
    assert not anatomy["errors"] and len(anatomy["rows"]) == 8
    for row in anatomy["rows"]:
        assert row["ms_per_step"] > 0 and row["hlo"]["while_loops"] >= 1, row["variant"]
        assert row["hlo"]["fusions"] + row["hlo"]["custom_calls"] + row["hlo"]["dots"] > 0
    by = {row["variant"]: row for row in anatomy["rows"]}
    # the loss without the eikonal term has no input gradient: fewer matrix products
    assert (
        by["no eikonal term: no input gradient (diagnostic)"]["hlo"]["dots"]
        < by["fit_udf's step (autodiff, Adam, targets per chunk)"]["hlo"]["dots"]
    )
    assert anatomy["targets_alone"]["targets_per_chunk_s"] > 0
    grid = json.loads((tmp_path / "udf_paper_grid.json").read_text())
    assert [(r["preset"], r["seed"]) for r in grid["rows"]] == [("paper_grid", s) for s in (0, 1, 2)] + [("paper", 0)]
    for row in grid["rows"]:
        assert row["config"]["far_field"] == ("grid" if row["preset"] == "paper_grid" else "none")
        assert row["heldout_mae_training_distribution"] > 0 and 0 <= row["safety"]["false_obstacle_rate"] <= 1


@pytest.mark.slow
def test_a_part_past_its_timeout_keeps_its_finished_rows(tmp_path):
    rec = gpu_all.run_subprocess("selftest_timeout", tmp_path, quick=True, timeout_s=30)
    assert rec["status"] == "partial" and rec["rows"] == [{"variant": "kept", "value": 1.0}]
    assert "before finishing" in rec["error"]


def test_ratios_from_records():
    records = [
        {
            "part": "policy_ours",
            "rows": [
                {"variant": "library highest", "batch": 1024, "state_steps_per_s": 3e6},
                {"variant": "fused highest", "batch": 1024, "state_steps_per_s": 4e6},
            ],
        },
        {
            "part": "policy_torch",
            "rows": [
                {"variant": "eager highest", "batch": 1024, "state_steps_per_s": 2e6},
                {"variant": "eager TF32", "batch": 1024, "state_steps_per_s": 9e6},
            ],
        },
        {
            "part": "udf_torch",
            "rows": [
                {"mode": "eager", "targets": "cdist_direct", "steps_per_s": 20.0},
                {"mode": "eager", "targets": "fast", "steps_per_s": 200.0},
                {"mode": "func_compile_cudagraphs", "targets": "fast", "steps_per_s": 400.0},
            ],
        },
        {"part": "udf_ours", "fit_udf": {"steps_per_s": 1000.0}},
    ]
    # a faster row that is not float32-highest is neither ours nor the reference in a ratio
    records[0]["rows"].append(
        {"variant": "fused tf32x3 (3-pass TF32, not highest)", "batch": 1024, "state_steps_per_s": 8e6}
    )
    lines = gpu_all.ratios(records)
    assert any("B=1024" in l and "2.00x" in l and "fused highest" in l for l in lines)  # TF32 is not the reference
    # the eager reference is the fast-target one, and the best torch mode is named beside it
    (udf_line,) = [l for l in lines if "fit_udf" in l]
    assert "fast targets) 200 = 5.00x" in udf_line and "func_compile_cudagraphs" in udf_line and "2.50x" in udf_line


@pytest.mark.slow
def test_jax_parts_run_on_the_cpu(tmp_path):
    records = gpu_all.main(["--quick", "--inline", "--out", str(tmp_path), "--part", "policy_ours", "udf_fused"])
    for r in records:
        assert r["status"] == "ok", r.get("error")
    policy = json.loads((tmp_path / "policy_ours.json").read_text())
    from importlib.metadata import version

    assert policy["env"]["mujoco"] == version("mujoco") and policy["env"]["mujoco-mjx"] == version("mujoco-mjx")
    assert {row["variant"] for row in policy["rows"]} >= {"library highest", "fused highest"}
    assert all(row["state_steps_per_s"] > 0 for row in policy["rows"])
    assert "skipped" in policy["errors"]["fused tf32x3 (3-pass TF32, not highest)"]
    # XLA:CPU runs precision "default" as float32: no error against "highest" there
    err = policy["precision_errors_vs_highest"]["library TF32 (precision=default)"]
    assert err["max_abs_f_error"] < 1e-6
    assert {row["variant"] for row in policy["rows"]} >= {
        "library highest, grid-blended field (default)",
        "fused highest, grid-blended field (default)",
    }
    assert policy["grid"]["grid_resolution"] == 16  # --quick
    udf = json.loads((tmp_path / "udf_fused.json").read_text())
    assert {row["variant"] for row in udf["rows"]} == {
        "fast fused_concat, in-step direct targets",
        "fast library loss, in-step direct targets",
        "fast fused_separate, in-step direct targets",
        "fast fused_concat, in-step mm+exact targets",
        "fused_concat (targets per chunk, as fit_udf)",
    }
    for row in udf["rows"]:
        assert row["steps"] == 40 and row["heldout_mae_training_distribution"] > 0
        assert row["targets"] in udf["target_algorithms"].values()
    # same batches, exact targets either way: the in-step runs end where the per-chunk one does
    final = {row["variant"]: np.asarray(row["final_losses"]) for row in udf["rows"]}
    ref = final["fused_concat (targets per chunk, as fit_udf)"]
    for name, losses in final.items():
        np.testing.assert_allclose(losses, ref, rtol=1e-3, err_msg=name)


@pytest.mark.slow
def test_bucketed_arm_rollout_chunks_match_one_call():
    """Padding to a bucket and splitting past ``maximum`` change nothing in the real rows
    (vmap keeps the rollouts independent): planar arm, analytic sphere field, 1e-6 rad."""
    import jax.numpy as jnp

    from _common import bucketed_arm_rollout
    from vger_jax.arm import ArmConfig, arm_rollout, load_arm, make_controller
    from vger_jax.policy import make_policy, sphere

    arm = load_arm("planar3")
    policy = make_policy(sphere(jnp.array([0.4, 0.3, 0.0]), 0.1), jnp.array([0.5, -0.3, 0.0]))
    controller = make_controller(policy, ArmConfig(avoidance="whole_arm"))
    lo, hi = np.asarray(arm.q_lower), np.asarray(arm.q_upper)
    q0 = jnp.asarray(np.random.default_rng(0).uniform(lo + 0.2 * (hi - lo), hi - 0.2 * (hi - lo), (5, arm.n_joints)))
    kw = dict(steps=4, dt=0.02, record_spheres=False)
    ref = arm_rollout(arm, controller, q0, **kw).joints
    padded = bucketed_arm_rollout(arm, controller, q0, **kw).joints  # 5 -> bucket 8
    chunked = bucketed_arm_rollout(arm, controller, q0, maximum=2, **kw).joints  # 2 + 2 + 1 (padded to 2)
    assert padded.shape == chunked.shape == ref.shape
    np.testing.assert_allclose(np.asarray(padded), np.asarray(ref), atol=1e-6)
    np.testing.assert_allclose(np.asarray(chunked), np.asarray(ref), atol=1e-6)
    assert float(jnp.abs(ref[:, -1] - ref[:, 0]).max()) > 1e-3  # it moved
    with pytest.raises(ValueError, match="power of two"):
        bucketed_arm_rollout(arm, controller, q0, maximum=3, **kw)


def test_a_flag_set_replaces_the_same_flag_already_set():
    merged = gpu_all.merge_xla_flags(
        "--xla_gpu_enable_triton_gemm=false --xla_force_host_platform_device_count=2", gpu_all.FLAG_SETS["triton"]
    )
    assert merged == "--xla_force_host_platform_device_count=2 --xla_gpu_enable_triton_gemm=true"
    assert gpu_all.merge_xla_flags("", "--a=1 --b=2") == "--a=1 --b=2"


def test_gemm_roofline_bounds_follow_from_the_measured_rate(tmp_path):
    ctx = gpu_all.Context(quick=True, out=tmp_path, tag=None, budget_s=60)
    rec = gpu_all.part_gemm_roofline(ctx)
    flops = rec["flops_per_state_step_excluding_trig"]
    jax_rows = [r for r in rec["rows"] if r["impl"] == "jax"]
    assert [r["batch"] for r in jax_rows] == [64, 256]
    for r in jax_rows:
        assert r["tflops"] == pytest.approx(2.0 * r["batch"] * 256 * 256 * r["gemms"] / r["best_s"] / 1e12)
        assert r["state_steps_per_s_bound"] == pytest.approx(r["tflops"] * 1e12 / flops)
        assert r["arm_steps_per_s_bound_17_points"] == pytest.approx(r["state_steps_per_s_bound"] / 17)
