"""Compile and run time of the brute-force exact targets (``vger_jax.udf.targets.brute_targets``)
per cloud size, one-stage min against the two-stage min over rows of ``POINT_BLOCK`` points.

Why: on a GPU, XLA took minutes to compile the one-stage min for some cloud sizes (EXPERIMENTS.md
§5.5). Each (size, formulation) runs in its own process with a timeout, so a slow compile is
recorded as "> timeout" instead of stalling the run. The queries are one paper-recipe chunk
(200 steps x 5000 queries); every formulation's distances are hashed, so equal hashes mean
bit-equal answers.

    python experiments/bench_brute_targets.py --out benchmarks/bench_brute_targets_gpu.json
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

CHILD = r"""
import hashlib, json, sys, time
import vger_jax  # noqa: F401  (XLA flags before jax starts)
import jax, jax.numpy as jnp, numpy as np
from vger_jax.udf.targets import brute_targets
n, point_block, n_queries = int(sys.argv[1]), (None if sys.argv[2] == "none" else int(sys.argv[2])), int(sys.argv[3])
rng = np.random.default_rng(0)
points = jnp.asarray(rng.uniform(-1, 1, (n, 3)).astype(np.float32))
queries = jnp.asarray(rng.uniform(-1.1, 1.1, (n_queries, 3)).astype(np.float32))
t0 = time.perf_counter()
fn = jax.jit(brute_targets, static_argnames=("block", "point_block")).lower(queries, points, point_block=point_block).compile()
compile_s = time.perf_counter() - t0
sys.path.insert(0, sys.argv[4])
from _common import time_calls
_, run_s, _ = time_calls(lambda: fn(queries, points), 3)
out = fn(queries, points)
print("RESULT " + json.dumps({"compile_s": compile_s, "run_s": run_s,
      "sha256": hashlib.sha256(np.asarray(out).tobytes()).hexdigest()[:16], "device": str(jax.devices()[0])}))
"""


def run_case(n: int, point_block: str, n_queries: int, timeout_s: float) -> dict:
    row = {"n_points": n, "point_block": point_block, "n_queries": n_queries}
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(
            [sys.executable, "-c", CHILD, str(n), point_block, str(n_queries), str(ROOT / "experiments")],
            capture_output=True,
            text=True,
            timeout=timeout_s,
        )
    except subprocess.TimeoutExpired:
        return row | {"status": "timeout", "timeout_s": timeout_s, "wall_s": time.perf_counter() - t0}
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    if proc.returncode != 0 or not lines:
        return row | {"status": "error", "stderr_tail": proc.stderr[-2000:]}
    return row | {"status": "ok", "wall_s": time.perf_counter() - t0} | json.loads(lines[-1][7:])


def main(argv=None) -> dict:
    from _common import environment, git_commit
    from vger_jax.storage import atomic_write_json

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="94208,99395,103105,10000", help="comma-separated cloud sizes")
    parser.add_argument(
        "--point-blocks", default="1024,4096,none", help="comma-separated: rows of the two-stage min, or none"
    )
    parser.add_argument("--queries", type=int, default=200 * 5000, help="queries per call (one paper chunk)")
    parser.add_argument("--timeout-s", type=float, default=60.0, help="per (size, formulation) process")
    parser.add_argument("--label", default="", help="e.g. the commit, for a machine without git")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    payload = {
        "what": "brute_targets compile and run time per cloud size; point_block none = one-stage min",
        "commit": args.label or git_commit(),
        "environment": environment(),
        "rows": [],
    }
    for point_block in args.point_blocks.split(","):
        for n in (int(s) for s in args.sizes.split(",")):
            row = run_case(n, point_block, args.queries, args.timeout_s)
            payload["rows"].append(row)
            atomic_write_json(args.out, payload)
            if row["status"] == "ok":
                shown = f"compile {row['compile_s']:.2f} s, run {row['run_s'] * 1e3:.1f} ms, {row['sha256']}"
            else:
                shown = row["status"] + (f" (> {args.timeout_s:.0f} s)" if row["status"] == "timeout" else "")
            print(f"N={n:>7} point_block={point_block:>5}: {shown}", flush=True)
    return payload


if __name__ == "__main__":
    main()
