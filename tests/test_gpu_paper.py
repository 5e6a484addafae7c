"""The paper-recipe GPU parts (experiments/gpu_paper.py) and their CPU-side preparation
(experiments/make_paper_clouds.py, experiments/_paper.py), on tiny configurations."""

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

EXPERIMENTS = Path(__file__).resolve().parent.parent / "experiments"


def _load(name):
    sys.path.insert(0, str(EXPERIMENTS))
    try:
        spec = importlib.util.spec_from_file_location(name, EXPERIMENTS / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(EXPERIMENTS))
    return module


def test_bootstrap_interval():
    paper = _load("_paper")
    one = paper.bootstrap_mean_ci([[0.3]])
    assert one["mean"] == one["lo"] == one["hi"] == 0.3
    constant = paper.bootstrap_mean_ci([[1.0, 1.0], [1.0]])
    assert constant["lo"] == constant["hi"] == 1.0 and constant["n"] == 3
    rng = np.random.default_rng(1)
    groups = [list(rng.normal(m, 0.1, 20)) for m in (0.0, 0.1, 0.2)]
    ci = paper.bootstrap_mean_ci(groups + [[float("nan")]])
    pooled = np.concatenate(groups)
    assert ci["mean"] == pytest.approx(pooled.mean()) and ci["dropped"] == 1 and ci["n_seeds"] == 3
    # The seed level dominates: the interval spans most of the spread of the seed means (0..0.2).
    assert ci["lo"] < pooled.mean() < ci["hi"] and ci["hi"] - ci["lo"] > 0.05
    assert paper.bootstrap_mean_ci([[]])["mean"] is None
    assert paper.fmt_ci(ci).count("[") == 1


@pytest.mark.slow
def test_traced_settings_equal_the_static_fit():
    """Read-out and far queries as traced flags give the fit the sweep's static program gives."""
    import jax

    from vger_jax.sweep.udf import HeldOut, UDFHyper, UDFSweepInputs, heldout_queries, make_udf_train

    gp = _load("gpu_paper")
    rng = np.random.default_rng(0)
    points = rng.uniform(-1, 1, (64, 3)).astype(np.float32)
    template = gp.recipe(True, n_points=64, surface_batch=32, width=16, steps=6)
    q_near, d_near, q_box, d_box = heldout_queries(points, HeldOut(n_queries=256))
    for output, far in (("linear", gp.FAR_FRACTION), ("abs", 0.0)):
        cfg = template.replace(output=output, far_fraction=far, seed=3)
        inputs = UDFSweepInputs(UDFHyper.of(cfg), points, q_near, d_near, q_box, d_box)
        static = jax.jit(make_udf_train(cfg, eval_batch=256))(jax.tree_util.tree_map(jax.numpy.asarray, inputs))
        fit = gp.run_fits([gp.FitJob("x", points, np.zeros(3), 1.0, 3, output, far)], template)
        f = np.asarray(fit["udfs"][0].normalized(q_near))
        assert np.mean(np.abs(f - d_near)) == pytest.approx(float(static["field_mae"]), rel=1e-5, abs=1e-7)
        assert fit["losses"][0, -1, 0] == pytest.approx(float(static["final_loss"]), rel=1e-5)


def test_field_metrics_definitions():
    """False/missed-obstacle rates on a field with a known error: f = d/4 far away."""
    gp = _load("gpu_paper")

    import jax.numpy as jnp
    from flax import struct

    @struct.dataclass
    class Quarter:
        k: float

        def normalized(self, x):
            return jnp.sqrt(jnp.sum(x * x, -1) + 1e-12) * self.k  # distance to the origin / 4

    held = {
        "near": np.array([[0.01, 0, 0], [0.3, 0, 0]], np.float32),
        "d_near": np.array([0.01, 0.3]),
        "box": np.array([[0.5, 0, 0], [0.04, 0, 0]], np.float32),
        "d_box": np.array([0.5, 0.04]),
    }
    gp._VG.clear()
    m = gp.field_metrics(Quarter(0.25), np.zeros((1, 3), np.float32), held)
    assert m["false_obstacle_rate"] == 1.0 and m["false_obstacle_queries"] == 1  # 0.125 < 0.5 / 2
    assert m["missed_obstacle_rate"] == 0.0 and m["missed_obstacle_queries"] == 1
    assert m["eikonal_abs_near"] == pytest.approx(0.75, abs=1e-4)
    gp._VG.clear()


@pytest.mark.slow
def test_gpu_parts_quick_without_open3d(tmp_path, monkeypatch):
    clouds = _load("make_paper_clouds")
    manifest = clouds.main(["--quick", "--out", str(tmp_path / "clouds"), "--scenes", "table", "--seeds", "0"])
    assert manifest["scenes"]["table"]["counts"]["s0/fusion"]["n_points"] == 500
    arrays, meta = clouds.load_scene(tmp_path / "clouds" / "table.npz")
    assert arrays["s0/ground_truth/points"].shape == (500, 3) and np.abs(arrays["s0/fusion/points"]).max() <= 1 + 1e-6
    # The GPU machine has no open3d: the GPU parts must not need it.
    import vger_jax._env as env

    monkeypatch.setitem(sys.modules, "open3d", None)
    monkeypatch.setattr(env, "_OPEN3D", None)
    gp = _load("gpu_paper")
    out = tmp_path / "gpu"
    summary = gp.part_udf_ablation(out, quick=True, seeds=(0,), precisions=("highest",))
    assert summary["status"] == "ok", summary
    data = json.loads((out / "udf_ablation" / "ablation_summary.json").read_text())
    assert len(data["settings"]) == 4 and set(data["winners"]) == set(gp.ABLATION_CRITERIA)
    paper = gp.part_paper_experiments(out, quick=True, clouds_dir=tmp_path / "clouds", seeds=[0], budget_s=None)
    assert paper["units_done"] == 1 and paper["units_failed"] == 0, paper
    unit = json.loads((out / "paper" / "trajectories_table_s0.json").read_text())
    assert unit["fields"]["ground_truth/udf"]["dfd_vs_ground_truth_udf"] == pytest.approx(
        [0.0] * unit["n_starts"], abs=1e-6
    )
    assert "paper: VGER" in (out / "paper" / "trajectories_paper.md").read_text()
    # Called again, nothing is refitted.
    again = gp.part_paper_experiments(out, quick=True, clouds_dir=tmp_path / "clouds", seeds=[0], budget_s=None)
    assert again["units_done"] == 1
    with pytest.raises(ValueError, match="not a readable"):
        clouds.load_scene(tmp_path / "clouds" / "manifest.json")
