"""Depth Anything V2 through transformers, tiny and RANDOMLY INITIALISED, on the GPU; and the
progress overhead on whatever device jax sees. No upstream checkouts, no weights download.

    python experiments/gpu_adapters_tiny.py --out OUT                  # tiny + small DA-V2, progress row
    python experiments/gpu_adapters_tiny.py --out OUT --sizes tiny --device cpu --progress-quick   # CPU smoke

Depth Anything (``gpu_adapters.run_depth_anything_transformers``): for each architecture in
--sizes (``tiny``: 0.21 M parameters; ``small``: the architecture of
Depth-Anything-V2-Small-hf) and each kind (relative; metric, max_depth 20) it builds
``transformers.DepthAnythingForDepthEstimation`` from a config with random weights, saves it in
hub format (config.json + model.safetensors + preprocessor_config.json) to a temporary folder,
loads it back through ``DepthAnythingV2Reconstructor`` (local files only: HF_HUB_OFFLINE), and
runs it on a test image: shapes, dtypes, load / predict / reconstruct time, peak GPU memory,
the adapter's pre/post-processing against transformers' own, and the reprojection check (the
unprojected points land on their pixel centres). Writes OUT/depth_anything_transformers.json.

Progress (``--progress``, on by default; ``--no-progress`` skips it): experiments/bench_progress.py
in a child process (so jax and torch do not share the card's memory in one process; jax is told
not to preallocate), a rollout-sized scan with and without progress reports, interleaved
repeats, median. Writes OUT/bench_progress.json.

Needs torch, transformers and jax; imports neither open3d nor mujoco. Writes OUT/gpu_adapters_tiny.json
(the summary of both) and prints it.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

# jax is imported with vger_jax (the adapters use none of it): keep it from taking the card's memory.
os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "experiments"))


def progress_overhead(out_dir: Path, *, quick: bool, timeout_s: float) -> dict:
    """experiments/bench_progress.py in a child process; its JSON, or the error."""
    out = out_dir / "bench_progress.json"
    cmd = [sys.executable, str(ROOT / "experiments" / "bench_progress.py"), "--out", str(out)]
    cmd += ["--quick", "--batch", "16", "--steps", "60", "--repeats", "3"] if quick else []
    # the repository root first, then whatever PYTHONPATH the caller set (the device's carried
    # wheels, e.g. tyro, live there: replacing it broke the child's ``import vger_jax``)
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
    env = {**os.environ, "XLA_PYTHON_CLIENT_PREALLOCATE": "false", "PYTHONPATH": path}
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return {"ok": False, "error": f"bench_progress.py ran past {timeout_s:g} s"}
    row = {"ok": proc.returncode == 0, "command": " ".join(cmd[1:]), "wall_s": round(time.perf_counter() - t0, 1)}
    if proc.returncode != 0:
        return {**row, "error": proc.stderr[-3000:]}
    result = json.loads(out.read_text())
    return {
        **row,
        "summary": proc.stdout.strip().splitlines()[-1],
        "device": result["environment"].get("device"),
        "batch": result["batch"],
        "steps": result["steps"],
        "overhead_cpu": result["overhead"],
        "overhead_wall": result["overhead_wall"],
        "median_s": result["median_s"],
        "within_target": result["within_target"],
        "same_trajectories": result["same_trajectories"],
    }


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--sizes", default="tiny,small", help="Depth Anything architectures: tiny, small")
    parser.add_argument("--device", default=None, help="torch device (default: cuda when available, else cpu)")
    parser.add_argument("--image", type=int, nargs=2, default=(480, 640), metavar=("H", "W"))
    parser.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True)
    parser.add_argument("--progress-quick", action="store_true", help="a tiny progress benchmark (CPU smoke)")
    parser.add_argument("--progress-timeout-s", type=float, default=480.0)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)

    import gpu_adapters
    from vger_jax.storage import atomic_write_json

    summary: dict = {"what": "tiny random Depth Anything V2 through transformers; progress overhead"}
    t0 = time.perf_counter()
    try:
        da = gpu_adapters.run_depth_anything_transformers(
            args.out, sizes=tuple(args.sizes.split(",")), device=args.device, image_size=tuple(args.image)
        )
        summary["depth_anything_transformers"] = {
            "device": da["device"],
            "torch": da["torch"],
            "transformers": da["transformers"],
            "runs": {k: {n: v for n, v in r.items() if n != "traceback"} for k, r in da["runs"].items()},
        }
    except Exception as err:  # recorded; the progress part still runs
        summary["depth_anything_transformers"] = {"ok": False, "error": f"{type(err).__name__}: {err}"}
    summary["depth_anything_s"] = round(time.perf_counter() - t0, 1)
    atomic_write_json(args.out / "gpu_adapters_tiny.json", summary)
    if args.progress:
        summary["progress"] = progress_overhead(args.out, quick=args.progress_quick, timeout_s=args.progress_timeout_s)
        atomic_write_json(args.out / "gpu_adapters_tiny.json", summary)
    summary["loaded_open3d_or_mujoco"] = sorted(m for m in ("open3d", "mujoco") if m in sys.modules)
    atomic_write_json(args.out / "gpu_adapters_tiny.json", summary)

    runs = summary["depth_anything_transformers"].get("runs", {})
    for label, r in runs.items():
        if not r.get("ok"):
            print(f"{label:<16} FAILED: {r.get('error', '')[:100]}")
            continue
        print(
            f"{label:<16} {r['parameters']:>10d} params  in {r['input_shape']} -> {r['prediction_shape']} "
            f"{r['prediction_dtype']}, {r['points']} pts {r['points_dtype']}, reproj {r['reprojection_px']:.1e} px, "
            f"load {r['load_s']:.2f} s, predict {r['predict_s']:.3f} s, peak {r['peak_gpu_gib']} GiB"
        )
    if "progress" in summary:
        p = summary["progress"]
        print(f"progress: {p['summary'] if p['ok'] else 'FAILED: ' + p['error'][-300:]}")
    return summary


if __name__ == "__main__":
    main()
