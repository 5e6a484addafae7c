"""Benchmark of the UDF fit: steps/s, compile time, wall time, peak memory, held-out accuracy.

    python experiments/bench_udf.py --out bench_udf_cpu.json --steps 200        # CPU, shortened
    python experiments/bench_udf.py --out bench_udf_gpu.json                    # the paper recipe

The cloud defaults to the embedded synthetic default cloud (10 000 points); pass ``--cloud``
(an .npz works without open3d, e.g. on a GPU machine). Writes one JSON file.
"""

from __future__ import annotations

import argparse
import platform
import resource
import sys
import time
from pathlib import Path

import vger_jax  # noqa: F401  (sets XLA flags before jax starts)

# isort: split

import jax
import numpy as np


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="JSON file to write")
    parser.add_argument("--cloud", type=Path, default=None, help="point cloud (default: embedded default cloud)")
    parser.add_argument("--steps", type=int, default=None, help="total steps (default: the paper's 16 000)")
    parser.add_argument("--nn-backend", default="auto", choices=["auto", "kdtree", "brute"])
    parser.add_argument("--steps-per-chunk", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--far-fraction", type=float, default=0.0, help="share of uniform box queries (paper: 0)")
    args = parser.parse_args(argv)

    from vger_jax.cloud import default_cloud_path, load_cloud
    from vger_jax.storage import atomic_write_json
    from vger_jax.udf import UDFConfig, fit_udf, udf_accuracy

    cloud_path = args.cloud or default_cloud_path()
    cloud = load_cloud(cloud_path)
    config = UDFConfig.paper(
        steps=args.steps,
        nn_backend=args.nn_backend,
        seed=args.seed,
        steps_per_chunk=args.steps_per_chunk,
        far_fraction=args.far_fraction,
    )
    t0 = time.perf_counter()
    result = fit_udf(cloud, config)
    wall = time.perf_counter() - t0
    acc = udf_accuracy(result.udf, result.training_points)
    dev = jax.devices()[0]
    mem = dev.memory_stats() if hasattr(dev, "memory_stats") else None
    t = result.report["timings"]
    record = {
        "benchmark": "udf_fit",
        "cloud": str(cloud_path),
        "synthetic_cloud": cloud_path == default_cloud_path(),
        "n_points": result.report["n_points"],
        "surface_batch": config.surface_batch,
        "steps": config.total_steps,
        "far_fraction": config.far_fraction,
        "nn_backend": result.report["nn_backend"],
        "compile_s": t["compile_s"],
        "train_s": t["train_s"],
        "steps_per_s": t["steps_per_s"],
        "wall_s": wall,
        "peak_device_bytes": (mem or {}).get("peak_bytes_in_use"),
        "peak_host_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
        "heldout_mae_training_distribution": acc["training_distribution"]["all"]["mean"],
        "heldout_mae_uniform_box": acc["uniform_box"]["all"]["mean"],
        "accuracy": acc,
        "device": str(dev),
        "device_kind": getattr(dev, "device_kind", None),
        "backend": jax.default_backend(),
        "versions": {
            "python": platform.python_version(),
            "jax": jax.__version__,
            "jaxlib": getattr(__import__("jaxlib"), "__version__", None),
            "flax": __import__("flax").__version__,
            "optax": __import__("optax").__version__,
            "numpy": np.__version__,
        },
        "host": {"machine": platform.machine(), "cpus": __import__("os").cpu_count()},
        "date": time.strftime("%Y-%m-%d"),
    }
    atomic_write_json(args.out, record)
    print(f"{'steps':>7} {'backend':>7} {'compile s':>9} {'train s':>8} {'steps/s':>8} {'MAE':>8} device")
    print(
        f"{record['steps']:>7} {record['nn_backend']:>7} {record['compile_s']:>9.1f} {record['train_s']:>8.1f} "
        f"{record['steps_per_s']:>8.1f} {record['heldout_mae_training_distribution']:>8.4f} {record['device_kind']}"
    )
    return record


if __name__ == "__main__":
    main(sys.argv[1:])
