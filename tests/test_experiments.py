"""The experiment scripts run in --quick mode and write their tables and figures."""

import json
from pathlib import Path

import pytest

from _experiments import load_experiment


def _check_outputs(out: Path, stem: str) -> dict:
    payload = json.loads((out / f"{stem}.json").read_text())
    assert payload["synthetic"] is True and payload["mode"] == "quick"
    markdown = (out / f"{stem}.md").read_text()
    assert "SYNTHETIC" in markdown and "|---|" in markdown
    return payload


def test_reconstruction_table_quick(tmp_path):
    payload = load_experiment("reconstruction_table").main(
        ["--quick", "--out", str(tmp_path), "--scenes", "table", "cabinet"]
    )
    _check_outputs(tmp_path, "reconstruction")
    for scene in ("table", "cabinet"):
        row = payload["results"][scene]
        for method in ("single_smeared", "single_exact", "fusion"):
            assert row[method]["chamfer"] == pytest.approx(row[method]["accuracy"] + row[method]["completeness"])
            assert row[method]["chamfer"] > row["sampling_floor"]["chamfer"] * 0.9
        # The fused multi-view cloud covers what one view cannot.
        assert row["fusion"]["completeness"] < row["single_exact"]["completeness"]
        for suffix in ("input", "frames", "clouds"):
            assert (tmp_path / f"{scene}_{suffix}.png").stat().st_size > 1000


def test_ablation_frames_quick(tmp_path):
    payload = load_experiment("ablation_frames").main(
        ["--quick", "--out", str(tmp_path), "--ks", "3", "10", "--noise", "0"]
    )
    _check_outputs(tmp_path, "ablation_frames")
    rows = payload["series_by_depth_noise_m"]["0"]
    assert rows["3"]["frames"] == [0, 10, 20]
    assert (tmp_path / "ablation_frames.png").exists() and (tmp_path / "ablation_frames_clouds.png").exists()


@pytest.mark.slow
def test_trajectory_table_quick(tmp_path):
    payload = load_experiment("trajectory_table").main(["--quick", "--out", str(tmp_path), "--scenes", "table"])
    _check_outputs(tmp_path, "trajectories")
    fields = payload["results"]["table"]["fields"]
    assert fields["exact"]["normalized_dfd_mean"] == 0.0
    for structure in ("single_smeared", "single_exact", "fusion", "ground_truth"):
        for kind in ("udf", "cloud"):
            assert 0.0 <= fields[f"{structure}/{kind}"]["success_rate"] <= 1.0
    assert (tmp_path / "trajectories_table.npz").exists()
    assert (tmp_path / "table_trajectories_udf.png").exists()


def test_bench_brute_targets_records_equal_hashes_and_timeouts(tmp_path):
    """The GPU compile benchmark on the CPU with tiny sizes: the one-stage and two-stage min give
    the same distances (hash), and a case past its timeout is recorded, not fatal."""
    bench = load_experiment("bench_brute_targets")
    out = tmp_path / "b.json"
    payload = bench.main(["--sizes", "300", "--point-blocks", "64,none", "--queries", "500", "--out", str(out)])
    rows = payload["rows"]
    assert [r["status"] for r in rows] == ["ok", "ok"] and rows[0]["sha256"] == rows[1]["sha256"]
    assert json.loads(out.read_text())["rows"] == rows
    slow = bench.run_case(300, "64", 500, timeout_s=0.01)
    assert slow["status"] == "timeout" and slow["timeout_s"] == 0.01


def test_field_trust_noise_measures_the_smoothing_against_the_exact_surface(tmp_path):
    module = load_experiment("field_trust_noise")
    payload = module.main(["--scenes", "stone", "--kinds", "sensor_single", "--out", str(tmp_path / "n.json")])
    assert (tmp_path / "n.md").read_text().startswith("All numbers are SYNTHETIC")
    (row,) = payload["rows"]
    assert row["bands"] and row["n_points"] > 1000
    for band in row["bands"]:
        # both smoothing fits (the plane, quick's before; the affine, quick's now) move the kept
        # points towards the exact surface
        assert band["smoothed"]["p50_m"] < band["raw"]["p50_m"]
        assert band["affine"]["p50_m"] < band["raw"]["p50_m"]
        assert 0 < band["smoothing_support_share_median"] <= 1
        assert "smoothed_radius_4" in band
