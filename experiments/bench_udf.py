"""Benchmark of the UDF fit: steps/s, compile time, wall time, peak memory, held-out accuracy.

    python experiments/bench_udf.py --out bench_udf_cpu.json --steps 200        # CPU, shortened
    python experiments/bench_udf.py --out bench_udf_gpu.json                    # the paper recipe
    python experiments/bench_udf.py --fit-default --out benchmarks/bench_udf_fit_cpu_default_2026-12-22.json \
        --tree base=/path/to/an/export/of/the/old/tree --tree this=. --repeats 2 --sensor-cloud cabinet

The cloud defaults to the embedded synthetic default cloud (10 000 points); pass ``--cloud``
(an .npz works without open3d, e.g. on a GPU machine). Writes one JSON file.

``--fit-default``: ``vger fit``'s default preset end to end, each run in a fresh process (as
a user runs it: interpreter start, imports and every compile included), for each ``--tree``
(a source tree put first on PYTHONPATH, so an older checkout can be measured beside this
one; runs alternate between trees). The process runs ``fit_command``'s stages one by one
(load, ``fit_udf`` with its checkpoint folder and history file, ``fit_metrics``,
``render_fit_figure``, ``write_fit_folder``) and times each, wall and process CPU; the parent
takes the whole process's wall time and CPU time (``os.wait4``) and the load average before
and after. Each record keeps the fit's accuracy, safety and safety_kept reports.
``--sensor-cloud SCENE``: also fit a synthetic sensor-like single view of SCENE
(``experiments/field_trust.py``'s ``sensor_single``: 320x240 with NaN rows, the sparse-point
filter on).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import vger_jax  # noqa: F401  (sets XLA flags before jax starts)

# isort: split

import jax
import numpy as np


def _child_fit(cloud: str, out: str, preset: str, steps: int | None) -> None:
    """One default-preset fit in this process, ``fit_command``'s stages timed; prints one JSON line."""
    from vger_jax.cloud import default_cloud_path, load_cloud
    from vger_jax.commands.fit import fit_history, fit_metrics, render_fit_figure, write_fit_folder
    from vger_jax.layout import FitFolder
    from vger_jax.udf import UDFConfig, fit_udf

    stages: dict[str, dict] = {}

    def timed(name, fn, *a, **k):
        t0, c0 = time.perf_counter(), time.process_time()
        value = fn(*a, **k)
        stages[name] = {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0}
        return value

    # interpreter start and imports: from the parent's spawn (wall) and the process's start (CPU)
    spawned = float(os.environ.get("BENCH_SPAWN_TIME", time.time()))
    stages["start_and_imports"] = {
        "wall_s": time.time() - spawned,
        "cpu_s": time.process_time(),
    }
    config = UDFConfig.preset(preset, **({"steps": steps} if steps else {}))
    pc = timed("load_cloud", load_cloud, Path(cloud))
    t0 = time.perf_counter()
    with fit_history(Path(out)) as history:
        result = timed(
            "fit_udf", fit_udf, pc, config, checkpoint_dir=FitFolder(out).checkpoint.root, on_chunk=history.on_chunk
        )
    synthetic = Path(cloud).resolve() == default_cloud_path().resolve()
    metrics = timed(
        "fit_metrics",
        fit_metrics,
        result,
        config,
        cloud=cloud,
        preset=preset,
        synthetic=synthetic,
        wall_s=time.perf_counter() - t0,
    )
    figure = timed("render_fit_figure", render_fit_figure, result, f"UDF of {Path(cloud).name}")
    timed("write_fit_folder", write_fit_folder, out, result, figure, metrics)
    record = {
        "stages": stages,
        "fit_timings": metrics["report"]["timings"],
        "steps": metrics["steps"],
        "config": metrics["config"],
        "n_points": metrics["report"]["n_points"],
        "n_full_cloud": metrics["report"]["n_full_cloud"],
        "preprocessing": metrics["report"]["preprocessing"],
        "heldout_mae_training_distribution": metrics["accuracy"]["training_distribution"]["all"]["mean"],
        "heldout_mae_uniform_box": metrics["accuracy"]["uniform_box"]["all"]["mean"],
        "final_loss": metrics["final_loss"],
        "safety": metrics["report"].get("safety"),
        "safety_kept": metrics["report"].get("safety_kept"),
    }
    print("BENCH_JSON " + json.dumps(record))


def _run_child(tree: Path, cloud: Path, preset: str, workdir: Path, steps: int | None) -> dict:
    """One fit in a fresh child process with ``tree`` first on PYTHONPATH (``--steps``: a shortened run)."""
    out = Path(tempfile.mkdtemp(prefix="fit_", dir=workdir))
    env = dict(os.environ, PYTHONPATH=str(tree.resolve()), PYTHONUNBUFFERED="1")
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child-fit", str(cloud), str(out), "--preset", preset]
    cmd += ["--steps", str(steps)] if steps else []
    load_before = os.getloadavg()
    t0 = time.perf_counter()
    env["BENCH_SPAWN_TIME"] = repr(time.time())
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    assert proc.stdout is not None and proc.stderr is not None
    stdout, stderr = proc.stdout.read(), proc.stderr.read()
    if status != 0:
        raise RuntimeError(f"fit in {tree} failed (status {status}):\n{stderr[-4000:]}")
    line = next(ln for ln in stdout.splitlines() if ln.startswith("BENCH_JSON "))
    record = json.loads(line[len("BENCH_JSON ") :])
    shutil.rmtree(out, ignore_errors=True)
    record.update(
        process_wall_s=wall,
        process_user_s=usage.ru_utime,
        process_sys_s=usage.ru_stime,
        process_cpu_s=usage.ru_utime + usage.ru_stime,
        peak_rss_bytes=usage.ru_maxrss * 1024,
        loadavg_before=list(load_before),
        loadavg_after=list(os.getloadavg()),
    )
    t = record["fit_timings"]
    record["training_steps_per_s"] = t.get("steps_per_s")
    return record


def _cpu_model() -> str | None:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def _sensor_cloud(scene: str, workdir: Path) -> Path:
    """The synthetic sensor-like single view of ``scene`` (field_trust.py's ``sensor_single``) as an .npz."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from field_trust import make_cloud
    from vger_jax.cloud import PointCloud, save_cloud

    points, _, _, _ = make_cloud(scene, "sensor_single")
    path = workdir / f"{scene}_sensor_single.npz"
    save_cloud(path, PointCloud(points=np.asarray(points, np.float32), source=f"synthetic sensor-like {scene}"))
    return path


def fit_default(args) -> dict:
    from vger_jax.cloud import default_cloud_path
    from vger_jax.storage import atomic_write_json

    trees = [(name, Path(path)) for name, path in (t.split("=", 1) for t in (args.tree or ["this=."]))]
    workdir = Path(tempfile.mkdtemp(prefix="bench_udf_fit_"))
    clouds = {"default_cloud": Path(args.cloud or default_cloud_path())}
    if args.sensor_cloud:
        clouds[f"{args.sensor_cloud}_sensor_single"] = _sensor_cloud(args.sensor_cloud, workdir)
    runs = []
    for cloud_name, cloud in clouds.items():
        repeats = args.repeats if cloud_name == "default_cloud" else 1
        for r in range(repeats):
            for name, tree in trees:
                rec = _run_child(tree, cloud, args.preset, workdir, args.steps)
                rec.update(tree=name, cloud=cloud_name, repeat=r)
                runs.append(rec)
                print(
                    f"{cloud_name:>26} {name:>8} #{r}: wall {rec['process_wall_s']:6.1f} s  CPU {rec['process_cpu_s']:6.1f} s  "
                    f"train {rec['fit_timings']['train_s']:6.1f} s ({rec['training_steps_per_s']:5.2f} steps/s)  "
                    f"load {rec['loadavg_before'][0]:.2f}->{rec['loadavg_after'][0]:.2f}  "
                    f"MAE {rec['heldout_mae_training_distribution']:.4f}  "
                    f"false {rec['safety']['false_obstacle_rate']:.5f} missed {rec['safety']['missed_obstacle_rate']:.5f}",
                    flush=True,
                )
    shutil.rmtree(workdir, ignore_errors=True)
    record = {
        "benchmark": "udf_fit_cpu_default_preset",
        "preset": args.preset,
        "steps_override": args.steps,
        "what": "vger fit's stages in a fresh process per run (interpreter, imports, compiles included); "
        "process wall and CPU (user + sys) from os.wait4",
        "trees": {name: str(tree) for name, tree in trees},
        "synthetic_clouds": True,
        "runs": runs,
        "host": {
            "machine": platform.machine(),
            "cpu_model": _cpu_model(),
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
        },
        "versions": {"python": platform.python_version(), "jax": jax.__version__, "numpy": np.__version__},
        "date": time.strftime("%Y-%m-%d"),
    }
    atomic_write_json(args.out, record)
    return record


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, help="JSON file to write")
    parser.add_argument("--fit-default", action="store_true", help="vger fit's default preset end to end (see above)")
    parser.add_argument("--preset", default="quick", help="--fit-default: the preset (default quick)")
    parser.add_argument("--tree", action="append", help="--fit-default: NAME=PATH source tree (repeatable)")
    parser.add_argument("--repeats", type=int, default=1, help="--fit-default: runs per tree on the default cloud")
    parser.add_argument("--sensor-cloud", default=None, help="--fit-default: also a sensor-like view of this scene")
    parser.add_argument("--child-fit", nargs=2, metavar=("CLOUD", "OUT"), help=argparse.SUPPRESS)
    parser.add_argument("--cloud", type=Path, default=None, help="point cloud (default: embedded default cloud)")
    parser.add_argument("--steps", type=int, default=None, help="total steps (default: the paper's 16 000)")
    parser.add_argument("--nn-backend", default="auto", choices=["auto", "kdtree", "brute"])
    parser.add_argument("--steps-per-chunk", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--far-fraction", type=float, default=0.0, help="share of uniform box queries (paper: 0)")
    args = parser.parse_args(argv)
    if args.child_fit:
        _child_fit(*args.child_fit, preset=args.preset, steps=args.steps)
        return {}
    if args.out is None:
        parser.error("--out is required")
    if args.fit_default:
        return fit_default(args)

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
