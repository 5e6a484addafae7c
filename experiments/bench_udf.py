"""Benchmark of the UDF fit: steps/s, compile time, wall time, peak memory, held-out accuracy.

    python experiments/bench_udf.py --out bench_udf_cpu.json --steps 200        # CPU, shortened
    python experiments/bench_udf.py --out bench_udf_gpu.json                    # the paper recipe
    python experiments/bench_udf.py --fit-default --out benchmarks/bench_udf_fit_cpu_default_2026-12-22.json \\
        --tree base=/path/to/an/export/of/the/old/tree --tree this=. --repeats 2 --sensor-cloud cabinet
    python experiments/bench_udf.py --fit-default --out x.json --tree autodiff=. --tree explicit=. \\
        --set autodiff:step=autodiff --set explicit:step=explicit    # one tree, two settings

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
``--step-ab``: the preset's training chunk (``--steps`` steps, default 50) with each
``UDFConfig.step``, alternated ``--repeats`` times in one process.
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


def _child_fit(cloud: str, out: str, preset: str, steps: int | None, overrides: dict) -> None:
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
    config = UDFConfig.preset(preset, **({"steps": steps} if steps else {}), **overrides)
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
        "heldout_mae_bands_training_distribution": {
            band: v["mean"] for band, v in metrics["accuracy"]["training_distribution"]["bands"].items()
        },
        "heldout_eikonal_abs_training_distribution": metrics["accuracy"]["training_distribution"]["eikonal_abs"],
        "surface_mean_abs_f": metrics["accuracy"]["surface_mean_abs_f"],
        "final_loss": metrics["final_loss"],
        "safety": metrics["report"].get("safety"),
        "safety_kept": metrics["report"].get("safety_kept"),
    }
    print("BENCH_JSON " + json.dumps(record))


def _run_child(tree: Path, cloud: Path, preset: str, workdir: Path, steps: int | None, overrides: dict) -> dict:
    """One fit in a fresh child process with ``tree`` first on PYTHONPATH (``--steps``: a shortened run)."""
    out = Path(tempfile.mkdtemp(prefix="fit_", dir=workdir))
    env = dict(os.environ, PYTHONPATH=str(tree.resolve()), PYTHONUNBUFFERED="1")
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child-fit", str(cloud), str(out), "--preset", preset]
    cmd += ["--steps", str(steps)] if steps else []
    cmd += ["--overrides", json.dumps(overrides)]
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


def _without_machine_paths(value, root: Path):
    """``value`` (JSON-ready) with every string under ``root`` made relative to it (a record
    names the project's files, not this machine's folders)."""
    prefix = str(root.resolve()) + os.sep
    if isinstance(value, str):
        return value[len(prefix) :] if value.startswith(prefix) else value
    if isinstance(value, dict):
        return {k: _without_machine_paths(v, root) for k, v in value.items()}
    if isinstance(value, list):
        return [_without_machine_paths(v, root) for v in value]
    return value


def _describe_tree(tree: Path) -> str:
    """A tree as the record names it: this checkout (its commit) or another (no machine paths)."""
    here = Path(__file__).resolve().parent.parent
    if tree.resolve() == here:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from _common import git_commit

        return f"this checkout at {git_commit(here)}"
    return "another source tree (the run's name says which)"


def _cpu_model() -> str | None:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _common import cpu_model

    return cpu_model()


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
    overrides: dict[str, dict] = {name: {} for name, _ in trees}
    for item in args.set or []:  # NAME:KEY=VALUE, VALUE as JSON (or a plain string)
        name, assignment = item.split(":", 1)
        key, value = assignment.split("=", 1)
        try:
            overrides[name][key] = json.loads(value)
        except json.JSONDecodeError:
            overrides[name][key] = value
    workdir = Path(tempfile.mkdtemp(prefix="bench_udf_fit_"))
    clouds = {"default_cloud": Path(args.cloud or default_cloud_path())}
    if args.sensor_cloud:
        clouds[f"{args.sensor_cloud}_sensor_single"] = _sensor_cloud(args.sensor_cloud, workdir)
    runs: list[dict] = []
    record = {
        "benchmark": "udf_fit_cpu_default_preset",
        "preset": args.preset,
        "steps_override": args.steps,
        "what": "vger fit's stages in a fresh process per run (interpreter, imports, compiles included); "
        "process wall and CPU (user + sys) from os.wait4",
        "trees": {name: _describe_tree(tree) for name, tree in trees},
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
    for cloud_name, cloud in clouds.items():
        repeats = args.repeats if cloud_name == "default_cloud" else 1
        for r in range(repeats):
            for name, tree in trees:
                rec = _run_child(tree, cloud, args.preset, workdir, args.steps, overrides[name])
                rec.update(tree=name, cloud=cloud_name, repeat=r, overrides=overrides[name])
                rec = _without_machine_paths(rec, tree)
                runs.append(rec)
                atomic_write_json(args.out, record)  # after every run: a cut-short benchmark keeps what it measured
                print(
                    f"{cloud_name:>26} {name:>8} #{r}: wall {rec['process_wall_s']:6.1f} s  CPU {rec['process_cpu_s']:6.1f} s  "
                    f"train {rec['fit_timings']['train_s']:6.1f} s ({rec['training_steps_per_s']:5.2f} steps/s)  "
                    f"load {rec['loadavg_before'][0]:.2f}->{rec['loadavg_after'][0]:.2f}  "
                    f"MAE {rec['heldout_mae_training_distribution']:.4f}  "
                    f"false {rec['safety']['false_obstacle_rate']:.5f} missed {rec['safety']['missed_obstacle_rate']:.5f}",
                    flush=True,
                )
    shutil.rmtree(workdir, ignore_errors=True)
    atomic_write_json(args.out, record)
    return record


def step_ab(args) -> dict:
    """``--step-ab``: the preset's training chunk with ``step = "autodiff"`` and ``"explicit"``,
    compiled once each, then run alternately ``--repeats`` times on the same batches (synthetic
    uniform points, targets |x|/10: the cost does not depend on them); per run wall and process
    CPU per step and the load average."""
    import jax.numpy as jnp

    from vger_jax.storage import atomic_write_json
    from vger_jax.udf import UDFConfig
    from vger_jax.udf.sampling import sample_chunk
    from vger_jax.udf.train import init_state, make_train_chunk

    size = args.steps or 50
    base = UDFConfig.preset(args.preset)
    points = jnp.asarray(np.random.default_rng(0).uniform(-1, 1, (base.n_points, 3)), jnp.float32)
    batches = jax.jit(sample_chunk, static_argnums=(1, 3))(points, base, jnp.int32(0), size)
    targets = jnp.abs(batches.queries[..., 0]) * 0.1
    kinds = ("autodiff", "explicit")
    compiled, compile_s = {}, {}
    for kind in kinds:
        cfg = base.replace(step=kind)
        t0, c0 = time.perf_counter(), time.process_time()
        compiled[kind] = make_train_chunk(cfg).lower(init_state(cfg), batches, targets).compile()
        compile_s[kind] = {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0}
        jax.block_until_ready(compiled[kind](init_state(cfg), batches, targets))  # warm-up
    runs = {kind: [] for kind in kinds}
    for _ in range(args.repeats):
        for kind in kinds:
            state = jax.block_until_ready(init_state(base.replace(step=kind)))
            t0, c0 = time.perf_counter(), time.process_time()
            _, losses = compiled[kind](state, batches, targets)
            np.asarray(losses)
            runs[kind].append(
                {
                    "wall_ms_per_step": 1e3 * (time.perf_counter() - t0) / size,
                    "cpu_ms_per_step": 1e3 * (time.process_time() - c0) / size,
                    "loadavg_1min": os.getloadavg()[0],
                }
            )
    summary = {
        kind: {key: float(np.median([r[key] for r in runs[kind]])) for key in ("wall_ms_per_step", "cpu_ms_per_step")}
        for kind in kinds
    }
    record = {
        "benchmark": "udf_train_step_autodiff_vs_explicit",
        "preset": args.preset,
        "surface_batch": base.surface_batch,
        "query_batch": base.query_batch,
        "width": base.width,
        "steps_per_run": size,
        "compile": compile_s,
        "runs": runs,
        "median": summary,
        "explicit_over_autodiff_cpu": summary["explicit"]["cpu_ms_per_step"] / summary["autodiff"]["cpu_ms_per_step"],
        "host": {"machine": platform.machine(), "cpu_model": _cpu_model(), "cpus": os.cpu_count()},
        "versions": {"python": platform.python_version(), "jax": jax.__version__},
        "date": time.strftime("%Y-%m-%d"),
    }
    atomic_write_json(args.out, record)
    for kind in kinds:
        print(
            f"{kind:>9}: median {summary[kind]['wall_ms_per_step']:.1f} ms/step wall, "
            f"{summary[kind]['cpu_ms_per_step']:.1f} ms CPU"
        )
    return record


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--out", type=Path, help="JSON file to write")
    parser.add_argument("--fit-default", action="store_true", help="vger fit's default preset end to end (see above)")
    parser.add_argument(
        "--step-ab", action="store_true", help="the preset's chunk, step autodiff vs explicit, alternated (--repeats)"
    )
    parser.add_argument("--preset", default="quick", help="--fit-default: the preset (default quick)")
    parser.add_argument("--tree", action="append", help="--fit-default: NAME=PATH source tree (repeatable)")
    parser.add_argument("--repeats", type=int, default=1, help="--fit-default: runs per tree on the default cloud")
    parser.add_argument("--sensor-cloud", default=None, help="--fit-default: also a sensor-like view of this scene")
    parser.add_argument(
        "--set", action="append", help="--fit-default: NAME:KEY=VALUE config override for tree NAME (repeatable)"
    )
    parser.add_argument("--child-fit", nargs=2, metavar=("CLOUD", "OUT"), help=argparse.SUPPRESS)
    parser.add_argument("--overrides", default="{}", help=argparse.SUPPRESS)
    parser.add_argument("--cloud", type=Path, default=None, help="point cloud (default: embedded default cloud)")
    parser.add_argument("--steps", type=int, default=None, help="total steps (default: the paper's 16 000)")
    parser.add_argument("--nn-backend", default="auto", choices=["auto", "kdtree", "brute"])
    parser.add_argument("--steps-per-chunk", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--far-fraction", type=float, default=0.0, help="share of uniform box queries (paper: 0)")
    args = parser.parse_args(argv)
    if args.child_fit:
        _child_fit(*args.child_fit, preset=args.preset, steps=args.steps, overrides=json.loads(args.overrides))
        return {}
    if args.out is None:
        parser.error("--out is required")
    if args.fit_default:
        return fit_default(args)
    if args.step_ab:
        return step_ab(args)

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
