"""experiments/policy_table.py's sensor fields: "sensor" hands the fit the organised scan (NaN
rows and pixel grid kept), so the preset's scan cleaning runs on it as it does in ``vger fit``;
"sensor_unfiltered" hands it the finite points only, and no cleaning runs."""

import types

import numpy as np

from _experiments import load_experiment
from vger_jax.cloud import PointCloud, Similarity
from vger_jax.scenes import get_scene
from vger_jax.udf import UDFConfig
from vger_jax.udf.train import prepare_points


def test_sensor_field_keeps_the_scan_organised_so_the_fit_filters_it():
    pt = load_experiment("policy_table")
    case = types.SimpleNamespace(scene=get_scene("table"), similarity=Similarity(center=np.zeros(3), scale=1.0))
    config = UDFConfig.quick()
    organised, grid, record, kept, genuine = pt._sensor_points(case, True, 0, organised=True, udf_config=config)
    finite, no_grid, record_finite, kept_finite, _ = pt._sensor_points(
        case, True, 0, organised=False, udf_config=config
    )
    assert organised.shape == (2 * 40 * 30, 3) and grid == (30, 40)  # --quick: 2 views of 40 x 30, every pixel a row
    assert no_grid is None
    rows_finite = np.all(np.isfinite(organised), axis=1)
    assert 0 < rows_finite.sum() < len(organised)  # the no-return pixels are NaN rows
    np.testing.assert_array_equal(organised[rows_finite], finite)
    assert record["points"] == record_finite["points"] == len(finite) and len(genuine) == len(finite) - record["flying"]
    assert 0 <= record["filter_dropped_flying"] <= min(record["flying"], record["filter_dropped"])
    # The fit's preprocessing, on the same clouds: quick cleans the organised scan on its grid
    # (flying pixels dropped, depth smoothed), and a cloud of finite points not at all.
    on = prepare_points(PointCloud(points=organised, grid=grid), config)
    off = prepare_points(PointCloud(points=finite), config)
    prep_on, prep_off = on.report["preprocessing"], off.report["preprocessing"]
    assert prep_on["flying_filter"] and prep_on["smoothed"] and record["smoothed"]
    assert prep_on["n_flying_dropped"] == record["filter_dropped"] > 0 and not prep_on["sparse_filter"]
    assert len(kept) == len(finite) - record["filter_dropped"] == len(on.full)
    np.testing.assert_allclose(kept, on.transform.to_world(on.full))
    assert not prep_off["nonfinite_rows"] and not prep_off["flying_filter"] and not prep_off["sparse_filter"]
    assert record_finite["filter_dropped"] == 0 and len(kept_finite) == len(finite)
    # Without the grid stages (the sparse-point filter on every scan with NaN rows), the record
    # follows that filter.
    sparse = UDFConfig.quick(flying_factor=None, smooth_factor=None, carve_margin=None, outlier_when="nonfinite")
    _, _, record_sparse, kept_sparse, _ = pt._sensor_points(case, True, 0, organised=True, udf_config=sparse)
    prep_sparse = prepare_points(PointCloud(points=organised, grid=grid), sparse).report["preprocessing"]
    assert prep_sparse["sparse_filter"] and not prep_sparse["flying_filter"]
    assert record_sparse["filter_dropped"] == prep_sparse["n_sparse_dropped"] == len(finite) - len(kept_sparse)
