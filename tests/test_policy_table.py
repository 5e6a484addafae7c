"""experiments/policy_table.py's sensor fields: "sensor" hands the fit the organised scan (NaN
rows kept), so the quick preset's sparse-point filter runs on it as it does in ``vger fit``;
"sensor_unfiltered" hands it the finite points only, and the filter does not run."""

import importlib.util
import sys
import types
from pathlib import Path

import numpy as np

from vger_jax.cloud import PointCloud
from vger_jax.scenes import get_scene
from vger_jax.udf import UDFConfig
from vger_jax.udf.train import prepare_points

EXPERIMENTS = Path(__file__).resolve().parent.parent / "experiments"


def _policy_table():
    spec = importlib.util.spec_from_file_location("experiment_policy_table", EXPERIMENTS / "policy_table.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(EXPERIMENTS))
    try:
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(EXPERIMENTS))
    return module


def test_sensor_field_keeps_the_scan_organised_so_the_fit_filters_it():
    pt = _policy_table()
    case = types.SimpleNamespace(scene=get_scene("table"), similarity=types.SimpleNamespace(scale=1.0))
    config = UDFConfig.quick()
    organised, record, kept, genuine = pt._sensor_points(case, True, 0, organised=True, udf_config=config)
    finite, record_finite, _, _ = pt._sensor_points(case, True, 0, organised=False, udf_config=config)
    assert organised.shape == (2 * 40 * 30, 3)  # --quick: 2 views of 40 x 30, every pixel a row
    rows_finite = np.all(np.isfinite(organised), axis=1)
    assert 0 < rows_finite.sum() < len(organised)  # the no-return pixels are NaN rows
    np.testing.assert_array_equal(organised[rows_finite], finite)
    assert record == record_finite and record["points"] == len(finite)
    assert 0 <= record["filter_dropped_flying"] <= min(record["flying"], record["filter_dropped"])
    assert len(kept) == len(finite) - record["filter_dropped"] and len(genuine) == len(finite) - record["flying"]
    # The fit's preprocessing: the filter runs on the organised scan only.
    on = prepare_points(PointCloud(points=organised), config).report["preprocessing"]
    off = prepare_points(PointCloud(points=finite), config).report["preprocessing"]
    assert on["nonfinite_rows"] and on["sparse_filter"] and on["n_sparse_dropped"] == record["filter_dropped"]
    assert not off["nonfinite_rows"] and not off["sparse_filter"]
