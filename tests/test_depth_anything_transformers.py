"""Depth Anything V2 through transformers, run for real on the CPU with a tiny randomly
initialised model (experiments/gpu_adapters.py's run_depth_anything_transformers, as on the
GPU machine). Needs torch and transformers, which CI does not install: skipped there. The
numpy conversions it relies on are tested without torch in tests/test_host_adapters.py."""

import importlib.util
import json
from pathlib import Path

import pytest

pytest.importorskip("torch")
pytest.importorskip("transformers")

EXPERIMENTS = Path(__file__).resolve().parent.parent / "experiments"
PREPROCESS_TOL = 1e-6  # normalised pixel values: the same PIL resize, float32 rounding only
POSTPROCESS_RTOL = 1e-4  # of the map's largest value: torch's float32 bicubic vs numpy float64 (seen 7e-6)
REPROJECTION_TOL_PX = 1e-3  # float32 points projected back onto their pixel centres (seen 4e-6 px)


def _gpu_adapters():
    spec = importlib.util.spec_from_file_location("gpu_adapters", EXPERIMENTS / "gpu_adapters.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_tiny_random_model_through_the_adapter_matches_transformers(tmp_path):
    report = _gpu_adapters().run_depth_anything_transformers(
        tmp_path, sizes=("tiny",), device="cpu", image_size=(45, 70)
    )
    assert json.loads((tmp_path / "depth_anything_transformers.json").read_text()) == report
    for kind in ("relative", "metric"):
        run = report["runs"][f"tiny_{kind}"]
        assert run["ok"], run.get("traceback")
        assert run["backend"] == "transformers" and run["kind"] == kind
        assert {"config.json", "model.safetensors"} <= set(run["files"])
        assert run["input_shape"] == run["reference_input_shape"] == [1, 3, 336, 518]  # 70 px wide: 518 / 70 wins
        assert run["pixel_values_max_abs_diff"] <= PREPROCESS_TOL
        assert run["prediction_shape"] == [45, 70]
        assert run["prediction_max_rel_diff_vs_transformers"] <= POSTPROCESS_RTOL
        low, high = run["prediction_range"]
        assert high - low > 0.1  # the rescaled head gives a map that varies
        assert run["points"] > 0
        assert run["reprojection_px"] <= REPROJECTION_TOL_PX
        assert run["prediction_dtype"] == run["points_dtype"] == run["model_dtype"].removeprefix("torch.") == "float32"
    metric = report["runs"]["tiny_metric"]
    assert metric["max_depth"] == 20.0 and metric["prediction_range"][0] > 0.0 and metric["prediction_range"][1] < 20.0
    assert report["runs"]["tiny_relative"]["max_depth"] is None
