"""Every GPU measurement of the benchmark issue in one script: one JSON per part, a table last.

    PYTHONUNBUFFERED=1 python experiments/gpu_all.py --out /tmp/gpu_all --bundle $OUT/gpu_all.tar.gz --part call1
    python experiments/gpu_all.py --list                       # parts, groups, estimated seconds
    python experiments/gpu_all.py --quick --out /tmp/smoke     # CPU smoke test, tiny configs

Parts (``--part NAME ...``; a group name expands to its parts; default: every part):

* ``env``: card, versions, the card's float32 / TF32 peaks (datasheet by name: H100 SXM, H100
  PCIe, H100 NVL, H200; and SMs x 128 lanes x 2 x max clock where NVML answers), the SIREN's
  FLOPs per state-step (counted, ``vger_jax.udf.siren_grad``) and the float32 FLOP limit of
  the policy they give.
* ``pallas_field``: the Pallas probe (benchmarks/pallas_field.py): one (B, 256) x (256, 256)
  float32 GEMM through XLA vs a plain Pallas kernel, and the SIREN's value and gradient (library,
  vmap of value_and_grad, one fused Pallas kernel at several block sizes) in evaluations/s at
  B = 65536 and 16384, each Pallas row with its max difference from the library; a row whose
  lowering fails records the error.
* ``udf_ours``: ``fit_udf`` at the paper recipe (16 000 steps, |P| 10 000, |B_s| 5000, brute
  targets): steps/s, train s after compile, compile s, held-out MAE.
* ``udf_fused``: ``fit_udf``'s loop (``_chunk_loop``) and batches through other chunks: the exact
  targets computed inside each step (``siren_grad.make_fast_train_chunk``: fused concat,
  library loss, fused separate, matmul-ranked candidates), the explicit value-and-gradient
  chunk with targets per chunk as ``fit_udf`` (``make_fused_train_chunk``), and concat with
  3-pass TF32 matmuls (labelled: not float32 highest). Each row names its target algorithm.
* ``udf_speed``: what bounds ``fit_udf``'s step at the paper recipe (4000 steps a row, fit_udf's
  loop): ``lax.scan`` unrolled 1, 2, 4, 8 times, the explicit step, 1000-step chunks, |B_s|
  halved twice (a launch-bound step does not get faster with less work).
* ``udf_anatomy``: where the step's time goes: variants that each remove one piece of work (Adam
  flattened or replaced by SGD, no eikonal term, TF32 matmuls, targets in the step), the target
  program alone, kernel counts.
* ``udf_paper_grid``: ``fit_udf`` at ``UDFConfig.paper_grid`` (the recipe with the distance grid
  and full-cloud targets), seeds 0-2, and the paper as written beside it: held-out MAE by band,
  the field-trust metrics, timings.
* ``udf_torch``: the PyTorch reference (benchmarks/reference_torch/udf.py) with exact ``fast``
  targets (matmul-ranked candidates recomputed by direct differences; the headline), modes
  eager, func_compile, func_compile_cudagraphs, func, compile; and eager with the
  ``torch.cdist`` direct-difference targets of the 2026-12-15 run (labelled); each failure
  recorded with its error.
* ``policy_ours``: rollouts at B = 1024, 4096, 16384, 65536 (state-steps/s) and the in-scan
  single-state step, library field vs fused field, float32 highest; TF32 rows labelled.
* ``policy_grid``: policy_ours's library and fused rows at the two largest B beside the
  grid-blended default field (``UDFConfig.quick``'s class: the SIREN and a 128³ distance grid).
* ``policy_torch``: the PyTorch batched rollout (benchmarks/reference_torch/policy.py), eager,
  same B, same in-scan step; TF32 rows labelled. ``policy_torch_compile``: the torch.func step
  under torch.compile, per B.
* ``arm``: Panda, 16 link spheres, whole-arm avoidance, arm-steps/s at B = 16384 and 65536,
  compile s; batch sizes padded to a power of two (``_common.bucketed_arm_rollout``), so one
  compile serves 12 000 and 16 384, and 65 536 run as 4 calls of 16 384 rows shares it too
  (``maximum``) beside its own compile; library field vs fused field, with the arm's default
  kinematics ("chain"), and the library field at 16 384 with "mjx" kinematics last (one more
  compile; each row and the part's ``arm`` record name the kinematics).
* ``guidance``: experiments/bench_guidance.py if it exists (``gpu_part(ctx)`` or ``main``).
* parts of experiments/gpu_paper.py if it exists: its ``PARTS = {name: fn(ctx) -> dict}``.
* ``NAME.FLAGSET``: part NAME with extra XLA flags (``FLAG_SETS``: triton_any, autotune0, cublas, triton, cmdbuf),
  e.g. ``policy_ours.triton_any``.

Each part runs in its own subprocess (``--inline`` runs them in this one) with a timeout, and
writes ``<out>/<part>.json`` with status ok / error / skipped, the error and traceback when it
failed, its results and a summary; a failed part never stops the next. ``--budget-s`` bounds
the whole run (parts that would start too late are skipped, recorded). The table of every
part's summary is printed last and written to ``<out>/gpu_all_table.md``; ``--bundle`` packs
the JSON files and the table into one .tar.gz (the device returns at most 8 files).

JAX does not preallocate GPU memory here (XLA_PYTHON_CLIENT_PREALLOCATE=false), so torch and
jax can share the card; the subprocess per part also frees it between parts.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import tarfile
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
FLAG_SETS = {
    "triton_any": "--xla_gpu_triton_gemm_any=true",  # every dot through XLA's Triton GEMM (fusible epilogues)
    "autotune0": "--xla_gpu_autotune_level=0",  # no GEMM autotuning: shorter compiles
    # cuBLAS for every GEMM: no Triton GEMM candidates to compile and autotune. The first
    # H100 run compiled the highest-precision programs in 10-25 s against 1.8-2.7 s with TF32,
    # a sign that the float32 GEMMs' autotuning is most of it.
    "cublas": "--xla_gpu_enable_triton_gemm=false",
    # Triton GEMMs back on: the XLA default, and the project's before 2026-12-22 (``import vger_jax``
    # now turns them off on a GPU, vger_jax._env.GPU_XLA_FLAG)
    "triton": "--xla_gpu_enable_triton_gemm=true",
    # while loops (lax.scan) captured as CUDA graphs with conditional nodes too, beside XLA's
    # default command-buffer types: no host round trip per loop iteration
    "cmdbuf": "--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,CONDITIONAL,WHILE",
}


def _pre_jax_setup(argv: list[str]) -> None:
    """Environment that must be set before jax starts: no preallocation, --xla-flags."""
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    for i, arg in enumerate(argv):
        extra = (
            argv[i + 1]
            if arg == "--xla-flags" and i + 1 < len(argv)
            else (arg.split("=", 1)[1] if arg.startswith("--xla-flags=") else None)
        )
        if extra:
            os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + extra).strip()


if __name__ == "__main__":
    _pre_jax_setup(sys.argv[1:])
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(REPO))

# --- card peaks --------------------------------------------------------------------------
# Vendor datasheet numbers at boost clock, dense (no sparsity), TFLOP/s: float32 on the CUDA
# cores, TF32 on the tensor cores.
CARD_PEAKS = {
    "H100 SXM": {"fp32_tflops": 66.9, "tf32_tflops": 494.7},
    "H100 PCIe": {"fp32_tflops": 51.2, "tf32_tflops": 378.0},
    "H100 NVL": {"fp32_tflops": 60.0, "tf32_tflops": 417.5},
    "H200": {"fp32_tflops": 66.9, "tf32_tflops": 494.7},
}
FP32_LANES_PER_SM = {"hopper": 128}
TRIG_FLOPS = 16  # FLOPs of one float32 sine or cosine by range reduction + polynomial (numerics.fast_sin)


def detect_card(name: str) -> str | None:
    """'H100 SXM', 'H100 PCIe', 'H100 NVL', 'H200' from a device name, or None."""
    n = name.upper()
    if "H200" in n:
        return "H200"
    if "H100" in n:
        if "PCIE" in n:
            return "H100 PCIe"
        if "NVL" in n:
            return "H100 NVL"
        return "H100 SXM"  # 'NVIDIA H100 80GB HBM3' is the SXM part (PCIe has HBM2e)
    return None


def flop_limit(peak_tflops: float | None) -> dict:
    """The policy's float32 state-steps/s limit at ``peak_tflops`` from the counted FLOPs."""
    from vger_jax.udf.siren_grad import policy_flops_per_state_step

    count = policy_flops_per_state_step()
    no_trig = count["flops_per_state_step_excluding_trig"]
    with_trig = no_trig + TRIG_FLOPS * count["trig_evaluations_per_state_step"]
    out = {
        "flops_per_state_step_excluding_trig": no_trig,
        "flops_per_state_step_with_trig": with_trig,
        "trig_flops_each": TRIG_FLOPS,
        "count": count,
    }
    if peak_tflops:
        out["state_steps_per_s_limit_excluding_trig"] = peak_tflops * 1e12 / no_trig
        out["state_steps_per_s_limit_with_trig"] = peak_tflops * 1e12 / with_trig
    return out


# --- the part registry ---------------------------------------------------------------------
PARTS: dict[str, dict] = {}
GROUPS = {
    "call1": ["env", "policy_ours", "policy_torch", "udf_ours", "udf_fused"],
    "call2": ["udf_torch", "arm", "policy_torch_compile"],
    "call3": ["policy_ours.triton_any", "udf_fused.autotune0", "arm.autotune0", "guidance"],
    # 2026-12-18 session: the fair torch UDF reference, in-step targets, the default (grid) field;
    # most important first (the run budget cuts the tail, recorded as skipped).
    "s2": ["env", "udf_fused", "udf_torch", "udf_ours", "policy_grid", "arm", "policy_torch_compile"],
    # the compile-time flag sets on the UDF chunks and the arm; the full policy rows
    "s2b": ["udf_fused.cublas", "arm.cublas", "policy_ours", "policy_torch", "udf_fused.autotune0"],
    # 2026-12-22 (third session): the GEMM bound beside the policy rows it bounds
    "s3": ["env", "gemm_roofline", "policy_grid", "policy_torch_compile"],
}


def part(name: str, estimate_s: float, description: str):
    def register(fn):
        PARTS[name] = {"fn": fn, "estimate_s": estimate_s, "description": description}
        return fn

    return register


class Context:
    """What a part gets: quick flag, output folder, the tag of its flag set, a time budget."""

    def __init__(self, quick: bool, out: Path, tag: str | None, budget_s: float, seed: int = 0):
        self.quick, self.out, self.tag, self.budget_s, self.seed = quick, out, tag, budget_s, seed
        self.started = time.perf_counter()
        self.name = None

    def elapsed(self) -> float:
        return time.perf_counter() - self.started

    def left(self) -> float:
        return self.budget_s - self.elapsed()

    def log(self, msg: str) -> None:
        print(f"[{self.elapsed():7.1f} s] {msg}", flush=True)

    def save_partial(self, payload: dict) -> None:
        """Writes what the part has so far (status "incomplete"): a part killed at its timeout
        keeps its finished measurements."""
        if self.name:
            _write_json(
                self.out / f"{self.name}.json",
                dict(payload, part=self.name, status="incomplete", wall_s=self.elapsed()),
            )


def _jax_env() -> dict:
    import jax

    dev = jax.devices()[0]
    env = {
        "python": platform.python_version(),
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "device": str(dev),
        "device_kind": getattr(dev, "device_kind", None),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "label": os.environ.get("GPU_ALL_LABEL", ""),
        "date_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()),
    }
    for mod in ("jaxlib", "flax", "optax", "numpy"):
        try:
            env[mod] = __import__(mod).__version__
        except Exception as err:  # noqa: BLE001
            env[mod] = f"unavailable ({err})"
    from importlib.metadata import PackageNotFoundError, version

    for dist in ("mujoco", "mujoco-mjx"):  # the arm's (carried as wheels on the GPU machine); not imported here
        try:
            env[dist] = version(dist)
        except PackageNotFoundError:
            env[dist] = "not installed"
    try:
        from _common import git_commit

        env["commit"] = git_commit(REPO)
    except Exception:  # noqa: BLE001
        env["commit"] = "unknown"
    return env


def _backend() -> str:
    import jax

    return jax.default_backend()


def _torch_device():
    import torch

    if not torch.cuda.is_available():
        torch.set_num_threads(1)  # a CPU smoke test: torch's thread pool spins against XLA's
        return torch.device("cpu")
    return torch.device("cuda")


def _set_torch_precision(tf32: bool) -> None:
    import torch

    torch.backends.cuda.matmul.allow_tf32 = tf32
    torch.backends.cudnn.allow_tf32 = tf32
    torch.set_float32_matmul_precision("high" if tf32 else "highest")


def _sync_torch():
    import torch

    if torch.cuda.is_available():
        torch.cuda.synchronize()


# Matmul settings: lax.Precision names, and multi-pass tensor-core algorithms whose error is
# near float32's (3 TF32 passes; 6 bf16 passes). Rows that use the latter say so: they are not
# "float32 highest".
PRESETS = {"tf32x3": "TF32_TF32_F32_X3", "bf16x6": "BF16_BF16_F32_X6"}


def matmul_precision(name: str):
    import jax

    if name in PRESETS:
        return getattr(jax.lax.DotAlgorithmPreset, PRESETS[name])
    return name


def _paper_udf(ctx: Context, precision: str = "highest"):
    import jax

    from vger_jax.udf import UDFConfig, init_udf

    config = UDFConfig(width=32 if ctx.quick else 256, matmul_precision=matmul_precision(precision))
    return init_udf(jax.random.key(ctx.seed), config)


def _grid_udf(ctx: Context, precision: str = "highest"):
    """The project's default field class (``UDFConfig.quick``: the SIREN blended with a 128³
    distance grid of the full default cloud, ``grid.py``), with the paper network at random
    init: the SIREN's cost plus the grid's trilinear read and blend. Returns (udf, grid s)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from vger_jax.cloud import default_cloud_path, load_cloud, prepare_cloud
    from vger_jax.udf import UDFConfig, init_udf
    from vger_jax.udf.grid import distance_grid

    config = UDFConfig.quick(
        width=32 if ctx.quick else 256,
        grid_resolution=16 if ctx.quick else 128,
        matmul_precision=matmul_precision(precision),
    )
    cloud = load_cloud(default_cloud_path())
    full, _, _ = prepare_cloud(cloud, n_points=len(cloud), method="uniform", seed=config.seed)
    t0 = time.perf_counter()
    grid = distance_grid(np.asarray(full.points, np.float64), config.grid_resolution, config.grid_half_width)
    grid_s = time.perf_counter() - t0
    udf = init_udf(jax.random.key(ctx.seed), config)
    return udf.replace(grid=jnp.asarray(grid, jnp.float32)), grid_s


def _precision_error(field, reference, n: int = 4096) -> dict:
    """max |f − f_ref| and max |∇f − ∇f_ref| / max |∇f_ref| at n points uniform in [-1, 1]³."""
    import jax
    import jax.numpy as jnp

    from vger_jax.policy import distance_and_gradient

    x = jax.random.uniform(jax.random.key(7), (n, 3), minval=-1.0, maxval=1.0)
    f, g = jax.jit(distance_and_gradient)(field, x)
    f0, g0 = jax.jit(distance_and_gradient)(reference, x)
    return {
        "max_abs_f_error": float(jnp.max(jnp.abs(f - f0))),
        "max_f": float(jnp.max(jnp.abs(f0))),
        "max_rel_grad_error": float(jnp.max(jnp.abs(g - g0)) / jnp.max(jnp.abs(g0))),
    }


def _paper_config(ctx: Context, **overrides):
    import jax

    from vger_jax.udf import UDFConfig

    backend = "brute" if jax.default_backend() != "cpu" else "kdtree"
    if ctx.quick:
        base = dict(n_points=600, surface_batch=300, width=32, steps=40, steps_per_chunk=20)
    else:
        base = {}
    base.update(nn_backend=backend, **overrides)
    return UDFConfig.paper(**base)


def _prepared_points(config):
    import numpy as np

    from vger_jax.cloud import default_cloud_path, load_cloud, prepare_cloud

    cloud = load_cloud(default_cloud_path())
    prepared, _, _ = prepare_cloud(
        cloud,
        n_points=config.n_points,
        confidence_threshold=config.confidence_threshold,
        confidence_percentile=config.confidence_percentile,
        method=config.subsample,
        seed=config.seed,
    )
    return np.asarray(prepared.points, np.float32)


def _accuracy(params, config, points_np) -> dict:
    import jax.numpy as jnp

    from vger_jax.udf import UDF, udf_accuracy

    udf = UDF(params=params, center=jnp.zeros(3, jnp.float32), scale=jnp.ones((), jnp.float32), config=config)
    acc = udf_accuracy(udf, points_np)
    return {
        "heldout_mae_training_distribution": acc["training_distribution"]["all"]["mean"],
        "heldout_mae_uniform_box": acc["uniform_box"]["all"]["mean"],
        "accuracy": acc,
    }


# What computes the exact targets d(q) = min_p |q − p| in each UDF row (the JSON says which).
TARGET_ALGORITHMS = {
    "brute": "vger_jax.udf.targets.brute_targets: brute force, direct differences, lax.map over 512-query "
    "blocks, one dispatch per chunk between chunks (fit_udf on a GPU); exact",
    "kdtree": "scipy cKDTree on the host, float64 (fit_udf on a CPU); exact",
    "in_step_direct": "siren_grad.nearest_distance_fused inside each scan step: brute force, direct differences, "
    "one fused reduction over (B_q, N); exact",
    "in_step_mm": "siren_grad.nearest_distance_mm inside each scan step: 4 candidates by the |p|^2 - 2 q.p matmul "
    "(float32 highest), distances recomputed by direct differences; the class of the torch 'fast' targets",
    "torch_fast": "reference_torch.udf.nearest_distance_fast: 4 candidates by addmm (|p|^2 - 2 q.p, TF32 off) per "
    "8192-query block, distances recomputed by direct differences; exact to float32 (tested vs float64)",
    "torch_cdist_direct": "reference_torch.udf.nearest_distance: torch.cdist(compute_mode="
    "'donot_use_mm_for_euclid_dist'); exact, unfused in PyTorch 2.11",
}


# --- parts ---------------------------------------------------------------------------------


@part("env", 15, "card, versions, peaks, FLOPs per state-step and the policy's float32 limit")
def part_env(ctx: Context) -> dict:
    import jax

    env = _jax_env()
    info: dict = {"env": env}
    try:
        info["nvidia_smi"] = subprocess.run(
            ["nvidia-smi", "--query-gpu=name,memory.total,clocks.max.sm,driver_version", "--format=csv"],
            capture_output=True,
            text=True,
            timeout=20,
        ).stdout
    except Exception as err:  # noqa: BLE001
        info["nvidia_smi"] = f"unavailable ({err})"
    name = env.get("device_kind") or ""
    card = detect_card(name)
    info["card"] = card
    info["datasheet_peaks"] = CARD_PEAKS.get(card)
    computed = None
    try:
        import pynvml

        pynvml.nvmlInit()
        handle = pynvml.nvmlDeviceGetHandleByIndex(0)
        clock_mhz = pynvml.nvmlDeviceGetMaxClockInfo(handle, pynvml.NVML_CLOCK_SM)
        sms = getattr(jax.devices()[0], "core_count", None)
        if sms is None:
            import torch

            sms = torch.cuda.get_device_properties(0).multi_processor_count
        computed = {
            "sms": sms,
            "max_sm_clock_mhz": clock_mhz,
            "fp32_tflops": sms * FP32_LANES_PER_SM["hopper"] * 2 * clock_mhz * 1e6 / 1e12,
        }
    except Exception as err:  # noqa: BLE001
        computed = {"unavailable": repr(err)}
    info["computed_fp32_peak"] = computed
    peak = (CARD_PEAKS.get(card) or {}).get("fp32_tflops") or (computed or {}).get("fp32_tflops")
    info["policy_flop_limit"] = flop_limit(peak)
    try:
        import torch

        info["torch"] = {
            "version": torch.__version__,
            "cuda": torch.version.cuda,
            "available": torch.cuda.is_available(),
        }
    except ImportError as err:
        info["torch"] = f"unavailable ({err})"
    lim = info["policy_flop_limit"]
    ctx.log(f"card {card} ({name}); fp32 peak {peak} TFLOP/s (datasheet), computed {computed}")
    ctx.log(
        f"policy FLOPs per state-step: {lim['flops_per_state_step_excluding_trig']} (+ trig: "
        f"{lim['flops_per_state_step_with_trig']}); float32 limit "
        f"{lim.get('state_steps_per_s_limit_excluding_trig', float('nan')) / 1e6:.1f} M state-steps/s "
        f"({lim.get('state_steps_per_s_limit_with_trig', float('nan')) / 1e6:.1f} M with trig)"
    )
    info["summary"] = [
        ["env", "card", card, ""],
        ["env", "fp32 peak (datasheet)", peak, "TFLOP/s"],
        ["env", "FLOPs/state-step (no trig)", lim["flops_per_state_step_excluding_trig"], "FLOP"],
        ["env", "fp32 limit (no trig)", lim.get("state_steps_per_s_limit_excluding_trig"), "state-steps/s"],
        ["env", "fp32 limit (trig 16 FLOP)", lim.get("state_steps_per_s_limit_with_trig"), "state-steps/s"],
    ]
    return info


ARM_FIELD_POINTS = 17  # Panda whole-arm: 16 link spheres + the end effector, one field evaluation each


@part(
    "gemm_roofline",
    60,
    "measured float32-highest GEMM throughput at the policy's shapes (JAX and torch): the bound it puts on "
    "state-steps/s and arm-steps/s for any implementation of the same network",
)
def part_gemm_roofline(ctx: Context) -> dict:
    """What the card's float32 GEMMs can do at the shapes one policy state-step needs.

    A state-step of the metric policy evaluates the SIREN's value and gradient: per 256x256
    hidden layer one forward GEMM ``(B, 256) @ (256, 256)`` and one backward GEMM with the
    transposed weight; with the paper's 3 x 256 network that is 4 square GEMMs (the 3->256 and
    256->1 layers are < 1 % of the FLOPs). Timed here is a chain of those GEMMs alone, no sine,
    no policy arithmetic, in float32 with highest-precision matmuls (no TF32) on both sides:
    JAX (``lax.fori_loop`` of the chain in one jit, XLA's GEMM choice) and torch (``torch.mm``
    in a Python loop, cuBLAS, TF32 off). The chain's measured FLOP/s, divided by the counted
    FLOPs of a state-step (``policy_flops_per_state_step``), bounds the state-steps/s of any
    implementation that does the same matmuls with the same GEMM library; the arm's bound is
    that over its ``ARM_FIELD_POINTS`` = 17 field points an arm-step (16 link spheres and the end
    effector). (The first run's JSON, 2026-12-22, divided by 16: ``arm_steps_per_s_bound_16_spheres``.)"""
    import jax
    import jax.numpy as jnp

    from vger_jax.udf.siren_grad import policy_flops_per_state_step

    count = policy_flops_per_state_step()
    flops_step = count["flops_per_state_step_excluding_trig"]
    width = 256
    sizes = [64, 256] if ctx.quick else [16384, 65536]
    reps = 4 if ctx.quick else 200  # GEMMs per timed call (each chain step is one GEMM)
    rows, summary, errors = [], [], {}
    key = jax.random.key(0)
    w1 = jax.random.normal(key, (width, width), jnp.float32) / width**0.5
    w2 = jax.random.normal(jax.random.key(1), (width, width), jnp.float32) / width**0.5

    @jax.jit
    def chain_jax(x):
        def body(i, y):
            # forward W1, W2, backward W2^T, W1^T: the 4 square GEMMs of a state-step
            y = jnp.dot(y, w1, precision="highest")
            y = jnp.dot(y, w2, precision="highest")
            y = jnp.dot(y, w2.T, precision="highest")
            return jnp.dot(y, w1.T, precision="highest")

        return jax.lax.fori_loop(0, reps // 4, body, x)

    from _common import time_calls

    gemms = (reps // 4) * 4
    repeats = 3 if ctx.quick else 5

    def add_row(impl: str, batch: int, timed) -> None:
        first, best, median = time_calls(timed, repeats)
        tflops = 2.0 * batch * width * width * gemms / best / 1e12
        bound = tflops * 1e12 / flops_step
        rows.append(
            {
                "impl": impl,
                "batch": batch,
                "gemms": gemms,
                "best_s": best,
                "median_s": median,
                "first_call_s": first,
                "tflops": tflops,
                "state_steps_per_s_bound": bound,
                "arm_steps_per_s_bound_17_points": bound / ARM_FIELD_POINTS,
            }
        )
        ctx.log(f"  {impl} GEMM chain B={batch}: {tflops:.1f} TFLOP/s -> bound {bound / 1e6:.1f} M state-steps/s")

    for batch in sizes:
        x = jax.random.normal(jax.random.key(2), (batch, width), jnp.float32)
        add_row("jax", batch, lambda: chain_jax(x))
    try:
        import torch

        _set_torch_precision(False)
        dev = _torch_device()
        tw1 = torch.from_numpy(jax.device_get(w1)).to(dev)
        tw2 = torch.from_numpy(jax.device_get(w2)).to(dev)
        tw1t, tw2t = tw1.t().contiguous(), tw2.t().contiguous()
        for batch in sizes:
            tx = torch.randn(batch, width, device=dev)

            def chain_torch():
                y = tx
                for _ in range(reps // 4):
                    y = torch.mm(torch.mm(torch.mm(torch.mm(y, tw1), tw2), tw2t), tw1t)
                _sync_torch()  # time_calls blocks on jax arrays only
                return y

            add_row("torch", batch, chain_torch)
    except Exception as err:  # noqa: BLE001
        errors["torch"] = f"{type(err).__name__}: {err}"[:2000]
    for r in rows:
        summary.append([f"gemm {r['impl']} 256x256 fp32 highest", f"B={r['batch']}", r["tflops"], "TFLOP/s"])
        summary.append([f"gemm {r['impl']} bound", f"B={r['batch']}", r["state_steps_per_s_bound"], "state-steps/s"])
    return {
        "env": _jax_env(),
        "what": part_gemm_roofline.__doc__,
        "flops_per_state_step_excluding_trig": flops_step,
        "square_gemms_per_state_step": 4,
        "rows": rows,
        "errors": errors,
        "summary": summary,
    }


# the Pallas probe's fused-kernel configurations: (block_rows, chunk, trig, inner, num_warps, precision)
# in the order they run; at the smaller B only the first two. A Triton compile takes ~6 s (inner
# "loop") to ~30 s ("unrolled"), so the Pallas field rows stop once the part has run PALLAS_FIELD_CAP_S (the rest are recorded as
# skipped). "highest" rows are float32 highest; the tf32x3 row is labelled (3 TF32 passes: not
# float32 highest).
PALLAS_FIELD_CONFIGS = [
    (32, 32, "poly", "loop", 4, "highest"),
    (64, 32, "poly", "loop", 8, "highest"),
    (32, 64, "poly", "loop", 4, "highest"),
    (64, 64, "poly", "loop", 8, "highest"),
    (16, 32, "poly", "loop", 4, "highest"),
    (32, 32, "libdevice", "loop", 4, "highest"),
    (32, 32, "poly", "loop", 4, "tf32x3"),
    (32, 32, "poly", "unrolled", 4, "highest"),  # compiles in ~30 s: last
]
PALLAS_FIELD_CAP_S = 75.0
PALLAS_GEMM_CONFIGS = [(64, 64, 32, 4), (128, 128, 32, 8)]  # (block_m, block_n, block_k, warps)


@part(
    "pallas_field",
    90,
    "Pallas (Triton) probe: one float32 GEMM through XLA vs a plain Pallas kernel, and the SIREN's value and "
    "gradient (library vs one fused Pallas kernel, benchmarks/pallas_field.py) in evaluations/s, with the max difference",
)
def part_pallas_field(ctx: Context) -> dict:
    """Can a Pallas kernel that computes the sines and cosines inside the GEMMs beat cuBLAS +
    XLA fusions for the policy's field evaluation (issue 16)? Float32, highest-precision
    matmuls (no TF32) except rows labelled otherwise.

    (a) ``gemm``: a chain of (B, 256) x (256, 256) GEMMs in one jit (``lax.fori_loop``): XLA
    (``jnp.dot``, precision highest: cuBLAS) against ``pallas_field.matmul_pallas`` (Triton's
    float32 IEEE dot) at a few block sizes: what Pallas's float32 dot can do at all.
    (b) ``field``: ``reps`` evaluations of f and ∇f at B points chained in one jit (each
    evaluation's points moved by 1e-3 ∇f, as a rollout does): the library's explicit pass
    (``siren_value_and_grad``), ``jax.vmap(jax.value_and_grad(Siren))``, and
    ``siren_value_and_grad_pallas`` at the configurations of ``PALLAS_FIELD_CONFIGS``; each
    Pallas row with max |Δf| and max |Δ∇f| against the library at the same points. A row whose
    lowering or compile fails records the exception and the part goes on."""
    import functools
    from typing import Any

    import jax
    import jax.numpy as jnp

    from _common import time_calls
    from benchmarks.pallas_field import matmul_pallas, siren_value_and_grad_pallas
    from vger_jax.udf.siren import Siren, init_siren
    from vger_jax.udf.siren_grad import siren_value_and_grad

    quick = ctx.quick
    width = 32 if quick else 256
    omega0 = 25.0
    sizes = [64] if quick else [65536, 16384]  # the B first
    reps = 2 if quick else 20  # GEMMs or field evaluations per timed call
    repeats = 2 if quick else 5
    gemm_configs = [(32, 16, 16, 4)] if quick else PALLAS_GEMM_CONFIGS
    field_configs = [(16, 16, "poly", "unrolled", 4, "highest"), (32, 16, "poly", "loop", 4, "highest")]
    if not quick:
        field_configs = PALLAS_FIELD_CONFIGS
    rows, summary, errors = [], [], {}
    payload = {"rows": rows, "errors": errors, "summary": summary}

    def err_text(e: BaseException) -> str:
        return f"{type(e).__name__}: {e}"[:3000]

    def skip(row: dict, why: str) -> None:
        row["skipped"] = why
        rows.append(row)

    def timed_row(row: dict, fn) -> dict:
        first, best, median = time_calls(fn, repeats)
        row.update(first_call_s=first, best_s=best, median_s=median)
        return row

    # (a) one square GEMM, chained
    w = jax.random.normal(jax.random.key(0), (width, width), jnp.float32) / width**0.5

    def gemm_chain(dot):
        return jax.jit(lambda x: jax.lax.fori_loop(0, reps, lambda i, y: dot(y), x))

    gemm_impls = [("xla", "highest", lambda y: jnp.dot(y, w, precision="highest"))]
    for bm, bn, bk, warps in gemm_configs:
        dot = functools.partial(matmul_pallas, w=w, block_m=bm, block_n=bn, block_k=bk, num_warps=warps)
        gemm_impls.append(("pallas", f"bm{bm} bn{bn} bk{bk} w{warps} highest", lambda y, dot=dot: dot(y)))
    for batch in sizes:
        x = jax.random.normal(jax.random.key(1), (batch, width), jnp.float32)
        for index, (impl, config, dot) in enumerate(gemm_impls):
            row = {"kind": "gemm", "impl": impl, "config": config, "batch": batch, "width": width, "reps": reps}
            if batch != sizes[0] and index >= 2:  # XLA and the first Pallas configuration
                skip(row, "only the first Pallas configuration at the smaller B")
                continue
            if ctx.left() < 20:
                skip(row, "part budget")
                continue
            try:
                timed_row(row, functools.partial(gemm_chain(dot), x))
                row["tflops"] = 2.0 * batch * width * width * reps / row["best_s"] / 1e12
                # the field's 4 square GEMMs per evaluation at this rate (the bound gemm_roofline reports)
                row["evals_per_s_bound_4_gemms"] = row["tflops"] * 1e12 / (4 * 2.0 * width * width)
                if impl == "pallas":
                    ref = jnp.dot(x, w, precision="highest")
                    row["max_abs_diff_vs_xla"] = float(jnp.max(jnp.abs(dot(x) - ref)))
                ctx.log(f"  gemm {impl} {config} B={batch}: {row['tflops']:.1f} TFLOP/s")
                summary.append([f"gemm {impl} {config}", f"B={batch}", row["tflops"], "TFLOP/s"])
            except Exception as e:  # noqa: BLE001
                row["error"] = err_text(e)
                ctx.log(f"  gemm {impl} {config} B={batch}: FAILED {row['error'][:300]}")
            rows.append(row)
            ctx.save_partial(payload)

    # (b) the field's value and gradient
    _, params = init_siren(jax.random.key(ctx.seed), hidden_layers=3, width=width, omega0=omega0, output="abs")
    module = Siren(hidden_layers=3, width=width, omega0=omega0, output="abs", precision="highest")

    def library(p, x):
        return siren_value_and_grad(p, x, omega0=omega0, output="abs", precision="highest")

    def autodiff(p, x):
        return jax.vmap(jax.value_and_grad(lambda xi: module.apply({"params": p}, xi)))(x)

    field_impls = [
        ("library", "siren_value_and_grad highest", library),
        ("autodiff", "vmap(value_and_grad) highest", autodiff),
    ]
    for bm, chunk, trig, inner, warps, prec in field_configs:
        kw: dict[str, Any] = dict(block_rows=bm, chunk=chunk, trig=trig, inner=inner, num_warps=warps)
        kw["precision"] = jax.lax.Precision.HIGHEST if prec == "highest" else matmul_precision(prec)
        label = f"bm{bm} chunk{chunk} {trig} {inner} w{warps} " + (
            "highest" if prec == "highest" else f"{prec} (not highest)"
        )
        field_impls.append(("pallas", label, functools.partial(siren_value_and_grad_pallas, omega0=omega0, **kw)))

    def field_chain(fn):
        def run(p, x):
            def body(i, carry):
                y, acc = carry
                f, g = fn(p, y)
                return y + 1e-3 * g, acc + jnp.sum(f)

            return jax.lax.fori_loop(0, reps, body, (x, jnp.zeros((), jnp.float32)))

        return jax.jit(run)

    for batch in sizes:
        x = jax.random.uniform(jax.random.key(2), (batch, 3), jnp.float32, -1.0, 1.0)
        f_ref, g_ref = jax.jit(library)(params, x)
        for index, (impl, config, fn) in enumerate(field_impls):
            row = {"kind": "field", "impl": impl, "config": config, "batch": batch, "width": width, "reps": reps}
            if batch != sizes[0] and index >= 4:  # library, autodiff and the first 2 Pallas configurations
                skip(row, "only the first 2 Pallas configurations at the smaller B")
                continue
            if impl == "pallas" and not quick and ctx.elapsed() > PALLAS_FIELD_CAP_S:
                skip(row, f"part time cap (PALLAS_FIELD_CAP_S = {PALLAS_FIELD_CAP_S:.0f} s)")
                continue
            if ctx.left() < 20:
                skip(row, "part budget")
                continue
            try:
                timed_row(row, functools.partial(field_chain(fn), params, x))
                row["evals_per_s"] = batch * reps / row["best_s"]
                if impl != "library":
                    f, g = jax.jit(fn)(params, x)
                    row["max_abs_df"] = float(jnp.max(jnp.abs(f - f_ref)))
                    row["max_abs_dgrad"] = float(jnp.max(jnp.abs(g - g_ref)))
                    row["max_abs_grad"] = float(jnp.max(jnp.abs(g_ref)))
                ctx.log(
                    f"  field {impl} {config} B={batch}: {row['evals_per_s'] / 1e6:.2f} M evals/s"
                    + (f", max|dgrad| {row['max_abs_dgrad']:.2e}" if "max_abs_dgrad" in row else "")
                )
                summary.append([f"field {impl} {config}", f"B={batch}", row["evals_per_s"], "evals/s"])
            except Exception as e:  # noqa: BLE001
                row["error"] = err_text(e)
                ctx.log(f"  field {impl} {config} B={batch}: FAILED {row['error'][:300]}")
                summary.append([f"field {impl} {config}", f"B={batch}", "error", row["error"][:80]])
            rows.append(row)
            ctx.save_partial(payload)
    return {"env": _jax_env(), "what": part_pallas_field.__doc__, **payload}


def _chunk_loop(
    points_np,
    config,
    chunk_fn,
    ctx: Context,
    label: str,
    in_step_targets: str | None = None,
    accuracy: bool = True,
    optimizer=None,
    kernel_counts: bool = False,
) -> dict:
    """fit_udf's loop (sample and targets of the next chunk while this one trains) around any
    jitted chunk; returns timings, the final parameters and the accuracy.

    ``in_step_targets``: the chunk computes its targets inside each step (``siren_grad.
    make_fast_train_chunk``) and gets the target points in their place; the value names how.
    ``optimizer``: the one ``chunk_fn`` was built on, when not the config's (its state is
    initialised for it). ``kernel_counts``: the compiled chunk's kernel counts in ``row["hlo"]``
    (``_hlo_counts``)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from vger_jax.udf.sampling import sample_chunk
    from vger_jax.udf.targets import KDTreeTargets, brute_targets
    from vger_jax.udf.train import init_state, resolve_backend

    points = jnp.asarray(points_np)
    backend = resolve_backend(config)
    tree = KDTreeTargets(points_np) if backend == "kdtree" else None
    targets_for = (
        (lambda b: jnp.asarray(tree(np.asarray(b.queries)))) if tree else (lambda b: brute_targets(b.queries, points))
    )
    if in_step_targets:
        targets_for = lambda b: points  # noqa: E731  (the chunk takes the target points)
    sample = jax.jit(sample_chunk, static_argnums=(1, 3))
    total, size = config.total_steps, config.steps_per_chunk
    state = init_state(config)
    if optimizer is not None:  # a chunk built on another optimiser: its own state
        state = state.replace(opt_state=optimizer.init(state.params))
    t0 = time.perf_counter()
    batches = sample(points, config, jnp.asarray(0, jnp.int32), min(size, total))
    targets = jax.block_until_ready(targets_for(batches))
    prep_s = time.perf_counter() - t0
    compiled, compile_s, extra = {}, 0.0, {}
    step, train_s, history = 0, 0.0, []
    cur = min(size, total)
    while step < total:
        if cur not in compiled:
            t0 = time.perf_counter()
            compiled[cur] = chunk_fn.lower(state, batches, targets).compile()
            compile_s += time.perf_counter() - t0
            if kernel_counts and "hlo" not in extra:
                extra["hlo"] = _hlo_counts(compiled[cur])
        fn = compiled[cur]
        nxt = step + cur
        t0 = time.perf_counter()
        if nxt < total:
            nsize = min(size, total - nxt)
            nb = sample(points, config, jnp.asarray(nxt, jnp.int32), nsize)
        state, losses = fn(state, batches, targets)
        if nxt < total:
            nt = targets_for(nb)
        losses = np.asarray(losses)
        train_s += time.perf_counter() - t0
        history.append(losses)
        step = nxt
        if nxt < total:
            batches, targets, cur = nb, nt, nsize
    hist = np.concatenate(history)
    if not np.all(np.isfinite(hist)):
        raise FloatingPointError(f"{label}: non-finite loss")
    row = {
        "variant": label,
        "steps": total,
        "compile_s": compile_s,
        "first_chunk_sample_and_targets_s": prep_s,
        "train_s": train_s,
        "steps_per_s": total / train_s,
        "final_losses": hist[-1].tolist(),
        "nn_backend": "in the step" if in_step_targets else backend,
        "targets": TARGET_ALGORITHMS["in_step_" + in_step_targets] if in_step_targets else TARGET_ALGORITHMS[backend],
        **extra,
    }
    try:
        row.update(
            _accuracy(state.params, config, points_np) if accuracy else {"heldout_mae_training_distribution": None}
        )
    except Exception as err:  # noqa: BLE001  (keep the timings when only the accuracy fails)
        row.update({"heldout_mae_training_distribution": None, "accuracy_error": f"{type(err).__name__}: {err}"[:2000]})
    mae = row["heldout_mae_training_distribution"]
    ctx.log(
        f"  {label}: {row['steps_per_s']:.0f} steps/s, train {train_s:.2f} s, compile {compile_s:.2f} s, "
        f"MAE {mae if mae is None else round(mae, 4)}"
    )
    return row


@part("udf_ours", 60, "fit_udf at the paper recipe: steps/s, train s, compile s, held-out MAE")
def part_udf_ours(ctx: Context) -> dict:
    import jax

    from vger_jax.cloud import default_cloud_path, load_cloud
    from vger_jax.udf import fit_udf, udf_accuracy

    config = _paper_config(ctx)
    t0 = time.perf_counter()
    result = fit_udf(load_cloud(default_cloud_path()), config)
    wall = time.perf_counter() - t0
    acc = udf_accuracy(result.udf, result.training_points)
    t = result.report["timings"]
    dev = jax.devices()[0]
    mem = dev.memory_stats() if hasattr(dev, "memory_stats") else None
    row = {
        "recipe": "paper (UDFConfig.paper)",
        "config": config.to_dict(),
        "steps": config.total_steps,
        "compile_s": t["compile_s"],
        "train_s": t["train_s"],
        "steps_per_s": t["steps_per_s"],
        "wall_s": wall,
        "nn_backend": result.report["nn_backend"],
        "peak_device_bytes": (mem or {}).get("peak_bytes_in_use"),
        "heldout_mae_training_distribution": acc["training_distribution"]["all"]["mean"],
        "heldout_mae_uniform_box": acc["uniform_box"]["all"]["mean"],
        "accuracy": acc,
    }
    ctx.log(
        f"fit_udf: {row['steps_per_s']:.0f} steps/s, train {row['train_s']:.2f} s, compile {row['compile_s']:.2f} s, "
        f"wall {wall:.1f} s, MAE {row['heldout_mae_training_distribution']:.4f}"
    )
    return {
        "env": _jax_env(),
        "fit_udf": row,
        "summary": [
            ["udf ours fit_udf", "steps/s", row["steps_per_s"], ""],
            ["udf ours fit_udf", "train s", row["train_s"], "s"],
            ["udf ours fit_udf", "compile s", row["compile_s"], "s"],
            ["udf ours fit_udf", "held-out MAE", row["heldout_mae_training_distribution"], ""],
        ],
    }


def _scan_chunk(cfg, optimizer=None, loss_fn=None, unroll: int = 1):
    """``train.make_train_chunk(cfg)`` with another optimiser, loss or scan unroll: jitted
    ``chunk(state, batches, targets) -> (state, losses)``."""
    import jax

    from vger_jax.udf.train import make_optimizer, make_train_step, step_loss

    step = make_train_step(None, optimizer or make_optimizer(cfg), cfg, loss_fn=loss_fn or step_loss(cfg))

    def train_chunk(state, batches, targets):
        return jax.lax.scan(step, state, (batches.surface, batches.queries, targets), unroll=unroll)

    return jax.jit(train_chunk, donate_argnums=0)


@part(
    "udf_speed",
    120,
    "what bounds fit_udf's step: scan unroll, the explicit step, chunk length, |B_s| (4000 steps each, fit_udf's loop)",
)
def part_udf_speed(ctx: Context) -> dict:
    """The paper recipe's optimiser step in ``fit_udf``'s loop (``_chunk_loop``: the next
    chunk's batches and brute-force targets drawn while this one trains), 4000 steps a row:
    ``lax.scan`` unrolled 1-8 times (fewer loop iterations, each a host round trip on a GPU),
    the explicit value-and-gradient step, 1000-step chunks, and |B_s| halved twice (a step
    whose time does not halve with its work is bound by launches, not arithmetic)."""

    steps = 40 if ctx.quick else 4000
    base = _paper_config(ctx, steps=steps)

    small = base.surface_batch
    variants = [
        ("autodiff, unroll 1 (fit_udf's chunk)", base, 1),
        ("autodiff, unroll 4", base, 4),
        ("explicit, unroll 1", base.replace(step="explicit"), 1),
        ("autodiff, unroll 2", base, 2),
        ("autodiff, unroll 8", base, 8),
        ("explicit, unroll 4", base.replace(step="explicit"), 4),
        ("autodiff, 1000-step chunks", base.replace(steps_per_chunk=10 if ctx.quick else 1000), 1),
        (f"autodiff, |B_s| {small // 2}", base.replace(surface_batch=small // 2), 1),
        (f"autodiff, |B_s| {small // 4}", base.replace(surface_batch=small // 4), 1),
    ]
    points = _prepared_points(base)
    rows, errors, summary = [], {}, []
    for label, cfg, unroll in variants:
        if ctx.left() < 15:
            errors[label] = "skipped: part time budget spent"
            continue
        try:
            row = _chunk_loop(points, cfg, _scan_chunk(cfg, unroll=unroll), ctx, label, accuracy=False)
            row.update(
                unroll=unroll, step_kind=cfg.step, surface_batch=cfg.surface_batch, steps_per_chunk=cfg.steps_per_chunk
            )
            row["ms_per_step"] = 1e3 / row["steps_per_s"]
            rows.append(row)
            summary.append([f"udf step {label}", "steps/s", row["steps_per_s"], ""])
            ctx.save_partial({"rows": rows, "errors": errors, "summary": summary})
        except Exception as err:  # noqa: BLE001
            errors[label] = f"{type(err).__name__}: {err}"[:2000]
            ctx.log(f"  {label} failed: {errors[label][:300]}")
    return {"env": _jax_env(), "config": base.to_dict(), "rows": rows, "errors": errors, "summary": summary}


def _hlo_counts(compiled) -> dict:
    """Kernels in an XLA program, roughly: fusions and custom calls (cuBLAS GEMMs on a GPU)."""
    import re

    text = compiled.as_text()
    return {
        "fusions": len(re.findall(r"= [^\n]*? fusion\(", text)),
        "custom_calls": len(re.findall(r"custom-call\(", text)),
        "dots": len(re.findall(r"= [^\n]*? dot\(", text)),
        "while_loops": len(re.findall(r"= [^\n]*? while\(", text)),
    }


@part(
    "udf_anatomy",
    120,
    "where the paper recipe's step time goes: Adam flattened, no optimiser, no eikonal term, TF32, targets per chunk, in-step targets",
)
def part_udf_anatomy(ctx: Context) -> dict:
    """Variants of ``fit_udf``'s step (4000 steps each, ``_chunk_loop``), each removing one
    piece of work, so the difference is what that piece costs: Adam on one flat vector
    (``optax.flatten``), plain SGD in place of Adam, the loss without the eikonal term (no
    input gradient, so no double backward), TF32 matmuls (GEMMs almost free; diagnostic,
    labelled), the exact targets computed in each step instead of per chunk
    (``make_fast_train_chunk``) with 200- and 1000-step chunks; the per-chunk target program
    timed alone; kernel counts of each compiled chunk."""
    import functools

    import jax
    import jax.numpy as jnp
    import optax

    from vger_jax.udf.siren import siren_for
    from vger_jax.udf.siren_grad import make_fast_train_chunk
    from vger_jax.udf.targets import brute_targets
    from vger_jax.udf.train import make_lr_schedule, make_optimizer

    steps = 40 if ctx.quick else 4000
    base = _paper_config(ctx, steps=steps)
    module = siren_for(base)

    def loss_no_eik(params, surface, queries, targets):
        f = lambda x: module.apply({"params": params}, x)  # noqa: E731
        l_fit = jnp.mean((f(queries) - targets) ** 2)
        l_surf = jnp.mean(jnp.abs(f(surface)))
        loss = l_fit + base.alpha_surf * l_surf
        return loss, jnp.stack([loss, l_fit, l_surf, jnp.zeros_like(loss)])

    def sgd(cfg):
        return optax.sgd(make_lr_schedule(cfg))

    chunk = _scan_chunk
    flat_adam, plain_sgd = optax.flatten(make_optimizer(base)), sgd(base)
    tf32 = base.replace(matmul_precision="default")
    long = base.replace(steps_per_chunk=10 if ctx.quick else 1000)
    variants = [
        ("fit_udf's step (autodiff, Adam, targets per chunk)", base, lambda: chunk(base), None, None),
        ("Adam on one flat vector (optax.flatten)", base, lambda: chunk(base, flat_adam), None, flat_adam),
        ("SGD in place of Adam (diagnostic)", base, lambda: chunk(base, plain_sgd), None, plain_sgd),
        ("no eikonal term: no input gradient (diagnostic)", base, lambda: chunk(base, loss_fn=loss_no_eik), None, None),
        ("TF32 matmuls (diagnostic, not highest)", tf32, lambda: chunk(tf32), None, None),
        (
            "in-step targets (make_fast_train_chunk, library loss)",
            base,
            lambda: make_fast_train_chunk(base, loss="library"),
            "direct",
            None,
        ),
        (
            "in-step targets, 1000-step chunks",
            long,
            lambda: make_fast_train_chunk(long, loss="library"),
            "direct",
            None,
        ),
        ("targets per chunk, 1000-step chunks", long, lambda: chunk(long), None, None),
    ]
    points = _prepared_points(base)
    rows, errors, summary = [], {}, []
    try:  # the per-chunk target program alone, as fit_udf dispatches it
        from vger_jax.udf.sampling import sample_chunk

        pts = jnp.asarray(points)
        batches = jax.jit(sample_chunk, static_argnums=(1, 3))(
            pts, base, jnp.asarray(0, jnp.int32), base.steps_per_chunk
        )
        fn = jax.jit(functools.partial(brute_targets))
        jax.block_until_ready(fn(batches.queries, pts))
        t0 = time.perf_counter()
        for _ in range(5):
            out = fn(batches.queries, pts)
        jax.block_until_ready(out)
        per_chunk = (time.perf_counter() - t0) / 5
        targets_row = {"targets_per_chunk_s": per_chunk, "targets_ms_per_step": 1e3 * per_chunk / base.steps_per_chunk}
        ctx.log(f"  brute targets alone: {per_chunk * 1e3:.1f} ms a {base.steps_per_chunk}-step chunk")
    except Exception as err:  # noqa: BLE001
        targets_row = {"error": f"{type(err).__name__}: {err}"[:2000]}
    for label, cfg, make, in_step, opt in variants:
        if ctx.left() < 15:
            errors[label] = "skipped: part time budget spent"
            continue
        try:
            fn = make()
            row = _chunk_loop(
                points, cfg, fn, ctx, label, in_step_targets=in_step, accuracy=False, optimizer=opt, kernel_counts=True
            )
            row["ms_per_step"] = 1e3 / row["steps_per_s"]
            rows.append(row)
            summary.append([f"udf anatomy {label}", "ms/step", row["ms_per_step"], "ms"])
            ctx.save_partial({"rows": rows, "errors": errors, "summary": summary, "targets_alone": targets_row})
        except Exception as err:  # noqa: BLE001
            errors[label] = f"{type(err).__name__}: {err}"[:2000]
            ctx.log(f"  {label} failed: {errors[label][:300]}")
    return {
        "env": _jax_env(),
        "config": base.to_dict(),
        "rows": rows,
        "targets_alone": targets_row,
        "errors": errors,
        "summary": summary,
    }


@part(
    "udf_paper_grid",
    120,
    "fit_udf at UDFConfig.paper_grid (the paper recipe + distance grid + full-cloud targets), seeds 0-2: MAE, safety",
)
def part_udf_paper_grid(ctx: Context) -> dict:
    """``fit_udf`` on the default cloud at ``UDFConfig.paper_grid`` (the paper's recipe with the
    default preset's distance grid and full-cloud targets), seeds 0, 1, 2; the paper recipe as
    written, seed 0, beside it: held-out MAE by band (``udf_accuracy``), the field-trust
    metrics (``report["safety"]``, against the cloud), timings."""
    from vger_jax.cloud import default_cloud_path, load_cloud
    from vger_jax.udf import UDFConfig, fit_udf, udf_accuracy

    cloud = load_cloud(default_cloud_path())
    quick = (
        dict(n_points=600, surface_batch=300, width=32, steps=40, steps_per_chunk=20, grid_resolution=16)
        if ctx.quick
        else {}
    )
    backend = "brute" if _backend() != "cpu" else "kdtree"
    runs = [("paper_grid", s) for s in (0, 1, 2)] + [("paper", 0)]
    rows, errors, summary = [], {}, []
    for preset, seed in runs:
        label = f"{preset} seed {seed}"
        if ctx.left() < 25:
            errors[label] = "skipped: part time budget spent"
            continue
        try:
            config = UDFConfig.preset(preset, seed=seed, nn_backend=backend, **quick)
            t0 = time.perf_counter()
            result = fit_udf(cloud, config)
            wall = time.perf_counter() - t0
            acc = udf_accuracy(result.udf, result.training_points)
            t = result.report["timings"]
            safety = result.report.get("safety") or {}
            row = {
                "preset": preset,
                "seed": seed,
                "config": config.to_dict(),
                "steps_per_s": t["steps_per_s"],
                "train_s": t["train_s"],
                "compile_s": t["compile_s"],
                "grid_s": t.get("grid_s"),
                "wall_s": wall,
                "heldout_mae_training_distribution": acc["training_distribution"]["all"]["mean"],
                "heldout_mae_uniform_box": acc["uniform_box"]["all"]["mean"],
                "accuracy": acc,
                "safety": safety,
            }
            rows.append(row)
            ctx.log(
                f"  {label}: MAE {row['heldout_mae_training_distribution']:.4f} / box {row['heldout_mae_uniform_box']:.4f}, "
                f"{row['steps_per_s']:.0f} steps/s, train {row['train_s']:.2f} s, wall {wall:.1f} s"
            )
            summary.append([f"udf {label}", "held-out MAE", row["heldout_mae_training_distribution"], ""])
            summary.append([f"udf {label}", "MAE box", row["heldout_mae_uniform_box"], ""])
            ctx.save_partial({"rows": rows, "errors": errors, "summary": summary})
        except Exception as err:  # noqa: BLE001
            errors[label] = f"{type(err).__name__}: {err}"[:2000]
            ctx.log(f"  {label} failed: {errors[label][:300]}")
    return {"env": _jax_env(), "rows": rows, "errors": errors, "summary": summary}


@part(
    "udf_fused",
    170,
    "fit chunks with in-step targets (fused concat/separate, library loss, mm targets) and the explicit pass, in fit_udf's loop",
)
def part_udf_fused(ctx: Context) -> dict:
    from vger_jax.udf.siren_grad import make_fast_train_chunk, make_fused_train_chunk

    config = _paper_config(ctx)
    points = _prepared_points(config)
    x3 = config.replace(matmul_precision=matmul_precision("tf32x3"))
    # Most important first: the part's budget cuts the tail. None: targets per chunk as fit_udf.
    variants = {
        "fast fused_concat, in-step direct targets": (
            config,
            lambda: make_fast_train_chunk(config, loss="fused", layout="concat", targets="direct"),
            "direct",
        ),
        "fast library loss, in-step direct targets": (
            config,
            lambda: make_fast_train_chunk(config, loss="library", targets="direct"),
            "direct",
        ),
        "fast fused_separate, in-step direct targets": (
            config,
            lambda: make_fast_train_chunk(config, loss="fused", layout="separate", targets="direct"),
            "direct",
        ),
        "fast fused_concat, in-step mm+exact targets": (
            config,
            lambda: make_fast_train_chunk(config, loss="fused", layout="concat", targets="mm"),
            "mm",
        ),
        "fused_concat (targets per chunk, as fit_udf)": (
            config,
            lambda: make_fused_train_chunk(config, "concat"),
            None,
        ),
        "fused_concat tf32x3 (not highest)": (x3, lambda: make_fused_train_chunk(x3, "concat"), None),
    }
    rows, errors, summary = [], {}, []
    for label, (cfg, make, in_step) in variants.items():
        if ctx.left() < 20:
            errors[label] = "skipped: part time budget spent"
            continue
        if "tf32x3" in label and _backend() == "cpu":
            errors[label] = "skipped: TF32 algorithms are not supported by XLA:CPU"
            continue
        try:
            row = _chunk_loop(points, cfg, make(), ctx, label, in_step_targets=in_step)
            rows.append(row)
            for metric in ("steps_per_s", "train_s", "compile_s", "heldout_mae_training_distribution"):
                summary.append([f"udf {label}", metric, row[metric], ""])
            ctx.save_partial({"rows": rows, "errors": errors, "summary": summary})
        except Exception as err:  # noqa: BLE001
            errors[label] = f"{type(err).__name__}: {err}"[:2000]
            ctx.log(f"  {label} failed: {errors[label][:300]}")
    return {
        "env": _jax_env(),
        "config": config.to_dict(),
        "rows": rows,
        "errors": errors,
        "summary": summary,
        "target_algorithms": TARGET_ALGORITHMS,
    }


@part(
    "udf_torch",
    150,
    "PyTorch reference of the recipe, exact fast targets: eager, func(+compile, +CUDA graphs), compile; cdist row",
)
def part_udf_torch(ctx: Context, only: tuple[tuple[str, str], ...] | None = None) -> dict:
    import jax.numpy as jnp
    import numpy as np
    import torch

    from benchmarks.reference_torch import udf as tudf

    _set_torch_precision(tf32=False)
    config = _paper_config(ctx)
    points_np = _prepared_points(config)
    device = _torch_device()
    points = torch.as_tensor(np.array(points_np), device=device)
    # (mode, targets, seconds of timed steps). "fast" targets are the headline reference; the
    # cdist-direct row is the 2026-12-15 reference, kept labelled. The eager row runs the whole
    # recipe when it fits its window (then its MAE is comparable with ours).
    runs = [
        ("eager", "fast", 20.0),
        ("func_compile", "fast", 10.0),
        ("func_compile_cudagraphs", "fast", 10.0),
        ("func", "fast", 6.0),
        ("compile", "fast", 6.0),
        ("eager", "cdist_direct", 6.0),
    ]
    if only is not None:
        runs = [r for r in runs if (r[0], r[1]) in only]
    if ctx.quick:
        runs = [(m, t, 6.0) for m, t, _ in runs]
    rows, summary = [], []
    for mode, targets, budget in runs:
        row = {
            "mode": mode,
            "targets": targets,
            "target_algorithm": TARGET_ALGORITHMS["torch_" + targets],
            "time_budget_s": budget,
            "precision": "float32 highest (TF32 off)",
        }
        if ctx.left() < 25:
            row["status"] = "skipped: part time budget spent"
            rows.append(row)
            continue
        t0 = time.perf_counter()
        try:
            r = tudf.train(
                points,
                mode=mode,
                steps=config.total_steps,
                surface_batch=config.surface_batch,
                hidden_layers=config.hidden_layers,
                width=config.width,
                omega0=config.omega0,
                output=config.output,
                seed=ctx.seed,
                time_budget_s=min(budget, max(ctx.left() - 20, 5)),
                targets=targets,
            )
            row.update(
                {
                    k: r[k]
                    for k in ("steps_run", "first_steps_s", "warmup_steps", "train_s", "steps_per_s", "adam_fused")
                }
            )
            row["status"] = "ok"
            row["train_s_full_recipe_estimate"] = config.total_steps / r["steps_per_s"] if r["steps_per_s"] else None
            if r["steps_run"] == config.total_steps:
                params = {k: {kk: jnp.asarray(vv) for kk, vv in v.items()} for k, v in r["model"].to_flax().items()}
                row.update(_accuracy(params, config, points_np))
            ctx.log(
                f"  torch {mode} ({targets} targets): {row['steps_per_s']:.0f} steps/s ({row['steps_run']} steps, "
                f"first {row['warmup_steps']} in {row['first_steps_s']:.1f} s)"
            )
            summary.append([f"udf torch {mode} ({targets} targets)", "steps/s", row["steps_per_s"], ""])
            if row.get("heldout_mae_training_distribution") is not None:
                summary.append(
                    [
                        f"udf torch {mode} ({targets} targets)",
                        "held-out MAE",
                        row["heldout_mae_training_distribution"],
                        "",
                    ]
                )
        except Exception as err:  # noqa: BLE001
            row["status"] = "error"
            row["error"] = f"{type(err).__name__}: {err}"[:3000]
            row["traceback_tail"] = traceback.format_exc()[-3000:]
            ctx.log(f"  torch {mode} ({targets} targets) failed: {row['error'][:300]}")
            summary.append([f"udf torch {mode} ({targets} targets)", "error", row["error"][:80], ""])
        row["wall_s"] = time.perf_counter() - t0
        rows.append(row)
        ctx.save_partial({"rows": rows, "summary": summary})
        if device.type == "cuda":
            torch.cuda.empty_cache()
    return {
        "env": _jax_env(),
        "torch": torch.__version__,
        "device": str(device),
        "config": config.to_dict(),
        "rows": rows,
        "summary": summary,
        "note": "targets per row (target_algorithm); batches from torch's RNG (same distribution); "
        "Adam fused=True on CUDA (one kernel for all parameters)",
        "target_algorithms": {k: v for k, v in TARGET_ALGORITHMS.items() if k.startswith("torch_")},
    }


def _policy_sizes(ctx: Context) -> list[int]:
    return [16, 64] if ctx.quick else [1024, 4096, 16384, 65536]


def _steps_for(ctx: Context, batch: int) -> int:
    if ctx.quick:
        return 10
    return int(min(2000, max(100, 2e7 // batch)))


def _policy_rows_jax(policy, ctx: Context, label: str, sizes) -> list[dict]:
    import jax

    from _common import time_calls
    from vger_jax.policy import rollout

    rows = []
    for batch in sizes:
        steps = _steps_for(ctx, batch)
        starts = jax.random.uniform(jax.random.key(1), (batch, 3), minval=-1.0, maxval=1.0)
        run = lambda: rollout(policy, starts, steps=steps, dt=0.01, goal_tolerance=0.0).trajectories
        first, best, median = time_calls(run, 2 if ctx.quick else 3)
        row = {
            "variant": label,
            "batch": batch,
            "steps": steps,
            "first_call_s": first,
            "best_s": best,
            "median_s": median,
            "state_steps_per_s": batch * steps / best,
            "state_steps_per_s_median": batch * steps / median,
        }
        rows.append(row)
        ctx.log(
            f"  {label} B={batch:6d} x {steps}: {row['state_steps_per_s'] / 1e6:8.2f} M state-steps/s "
            f"(first call {first:.2f} s)"
        )
    return rows


def _in_scan_jax(policy, ctx: Context, label: str) -> dict:
    import jax.numpy as jnp

    from _common import time_calls
    from vger_jax.policy import rollout

    steps = 200 if ctx.quick else 20000
    x = jnp.array([0.1, -0.2, 0.3], jnp.float32)
    first, best, median = time_calls(
        lambda: rollout(policy, x, steps=steps, dt=0.01, goal_tolerance=0.0).trajectories, 2 if ctx.quick else 5
    )
    row = {"variant": label, "steps": steps, "best_us": 1e6 * best / steps, "median_us": 1e6 * median / steps}
    ctx.log(f"  {label} in-scan single step: {row['best_us']:.2f} us (median {row['median_us']:.2f})")
    return row


@part(
    "udf_torch_eager", 40, "the PyTorch reference of the recipe, eager with the exact fast targets only (a short call)"
)
def part_udf_torch_eager(ctx: Context) -> dict:
    return part_udf_torch(ctx, only=(("eager", "fast"),))


@part(
    "policy_ours",
    180,
    "rollouts at B = 1024..65536 and the in-scan step: library vs fused field; grid field; TF32 rows",
)
def part_policy_ours(ctx: Context) -> dict:
    return _policy_ours(ctx)


@part("policy_grid", 90, "policy_ours's rows at the two largest B only: plain SIREN and the grid-blended default field")
def part_policy_grid(ctx: Context) -> dict:
    return _policy_ours(ctx, largest_only=True)


def _policy_ours(ctx: Context, largest_only: bool = False) -> dict:
    import jax.numpy as jnp

    from vger_jax.policy import PolicyConfig, make_policy
    from vger_jax.udf.siren_grad import fused_udf

    goal = jnp.array([0.5, 0.5, 0.5])
    sizes = _policy_sizes(ctx)
    rows, in_scan, errors, summary = [], [], {}, []
    grid_info: dict = {}

    def grid_field(fused: bool):
        udf, grid_s = _grid_udf(ctx)
        grid_info.update(
            grid_s=grid_s,
            grid_resolution=udf.config.grid_resolution,
            preset="quick (far_field=grid; the CPU default and the blend of paper_grid)",
        )
        return fused_udf(udf) if fused else udf

    variants = [
        ("library highest", lambda: _paper_udf(ctx), sizes),
        ("fused highest", lambda: fused_udf(_paper_udf(ctx)), sizes),
        ("library highest, grid-blended field (default)", lambda: grid_field(False), sizes[-2:]),
        ("fused highest, grid-blended field (default)", lambda: grid_field(True), sizes[-2:]),
        ("library TF32 (precision=default)", lambda: _paper_udf(ctx, "default"), sizes[-1:]),
        ("fused TF32 (precision=default)", lambda: fused_udf(_paper_udf(ctx, "default")), sizes[-1:]),
        ("fused tf32x3 (3-pass TF32, not highest)", lambda: fused_udf(_paper_udf(ctx, "tf32x3")), sizes[-1:]),
        ("fused bf16x6 (6-pass bf16, not highest)", lambda: fused_udf(_paper_udf(ctx, "bf16x6")), sizes[-1:]),
    ]
    precision_errors = {}
    reference = _paper_udf(ctx)
    if largest_only:  # the library and fused rows beside the grid ones, same B; no TF32 rows, no in-scan step
        variants = [(label, make, sizes[-2:]) for label, make, _ in variants if "highest" in label]
    for label, make_field, bs in variants:
        if ctx.left() < 15:
            errors[label] = "skipped: part time budget spent"
            continue
        if ("tf32x3" in label or "bf16x6" in label) and _backend() == "cpu":
            errors[label] = "skipped: multi-pass dot algorithms are not supported by XLA:CPU"
            continue
        if ctx.quick and label.startswith("fused TF32"):
            errors[label] = "skipped: --quick"
            continue
        try:
            field = make_field()
            if "highest" not in label:
                precision_errors[label] = _precision_error(field, reference)
            policy = make_policy(field, goal, config=PolicyConfig())
            got = _policy_rows_jax(policy, ctx, label, bs)
            rows += got
            summary += [
                [f"policy ours {label}", f"B={r['batch']}", r["state_steps_per_s"], "state-steps/s"] for r in got
            ]
            if "highest" in label and "grid" not in label and not largest_only:
                s = _in_scan_jax(policy, ctx, label)
                in_scan.append(s)
                summary.append([f"policy ours {label}", "in-scan step", s["best_us"], "us"])
            ctx.save_partial({"rows": rows, "in_scan": in_scan, "errors": errors, "summary": summary})
        except Exception as err:  # noqa: BLE001
            errors[label] = f"{type(err).__name__}: {err}"[:2000]
            ctx.log(f"  {label} failed: {errors[label][:300]}")
    return {
        "env": _jax_env(),
        "policy": "MetricPolicy(k=20, beta=100, eps=1e-8) over GoalAttractor(1, 1), Euler, dt 0.01, "
        "float32, SIREN 3x256 omega0 25 random reference init",
        "fields": "rows without 'grid-blended': the plain paper SIREN (comparable with 2026-12-15); "
        "'grid-blended field (default)': the same SIREN blended with a distance grid of the default cloud "
        "(UDFConfig.quick's field class, what vger fit/run give users)",
        "grid": grid_info,
        "rows": rows,
        "in_scan": in_scan,
        "precision_errors_vs_highest": precision_errors,
        "errors": errors,
        "summary": summary,
    }


def _torch_siren(ctx: Context, device):
    from benchmarks.reference_torch import udf as tudf

    udf = _paper_udf(ctx)
    c = udf.config
    model = tudf.Siren(c.hidden_layers, c.width, c.omega0, c.output).load_flax(udf.params).to(device)
    for p in model.parameters():
        p.requires_grad_(False)
    return model


def _policy_rows_torch(step, ctx, label, sizes, device, goal) -> list[dict]:
    import numpy as np
    import torch

    from benchmarks.reference_torch import policy as tpolicy

    rows = []
    for batch in sizes:
        steps = _steps_for(ctx, batch)
        gen = torch.Generator(device="cpu").manual_seed(1)
        starts = (torch.rand((batch, 3), generator=gen) * 2 - 1).to(device)
        _sync_torch()
        t0 = time.perf_counter()
        tpolicy.rollout(step, starts, steps, goal)
        _sync_torch()
        first = time.perf_counter() - t0
        times = []
        for _ in range(2 if ctx.quick else 3):
            _sync_torch()
            t0 = time.perf_counter()
            tpolicy.rollout(step, starts, steps, goal)
            _sync_torch()
            times.append(time.perf_counter() - t0)
        best, median = min(times), float(np.median(times))
        row = {
            "variant": label,
            "batch": batch,
            "steps": steps,
            "first_call_s": first,
            "best_s": best,
            "median_s": median,
            "state_steps_per_s": batch * steps / best,
            "state_steps_per_s_median": batch * steps / median,
        }
        rows.append(row)
        ctx.log(
            f"  torch {label} B={batch:6d} x {steps}: {row['state_steps_per_s'] / 1e6:8.2f} M state-steps/s "
            f"(first call {first:.2f} s)"
        )
    return rows


def _torch_in_scan(step, ctx, label, device, goal) -> dict:
    import torch

    from benchmarks.reference_torch import policy as tpolicy

    steps = 50 if ctx.quick else 2000
    x = torch.tensor([[0.1, -0.2, 0.3]], device=device)
    tpolicy.rollout(step, x, 20, goal)
    _sync_torch()
    t0 = time.perf_counter()
    tpolicy.rollout(step, x, steps, goal)
    _sync_torch()
    us = 1e6 * (time.perf_counter() - t0) / steps
    ctx.log(f"  torch {label} single-state step in a Python loop: {us:.1f} us")
    return {"variant": label, "steps": steps, "us_per_step": us}


@part("policy_torch", 120, "PyTorch batched rollout, eager autograd, same B; in-loop step; TF32 rows")
def part_policy_torch(ctx: Context) -> dict:
    import torch

    from benchmarks.reference_torch import policy as tpolicy

    device = _torch_device()
    model = _torch_siren(ctx, device)
    goal = torch.tensor([0.5, 0.5, 0.5], device=device)
    sizes = _policy_sizes(ctx)
    rows, in_scan, errors, summary = [], [], {}, []
    for label, tf32, bs in (("eager highest", False, sizes), ("eager TF32", True, sizes[-1:])):
        if ctx.left() < 15:
            errors[label] = "skipped: part time budget spent"
            continue
        try:
            _set_torch_precision(tf32)
            step = tpolicy.make_step(model, goal, dt=0.01, grad_mode="autograd")
            got = _policy_rows_torch(step, ctx, label, bs, device, goal)
            rows += got
            summary += [
                [f"policy torch {label}", f"B={r['batch']}", r["state_steps_per_s"], "state-steps/s"] for r in got
            ]
            if not tf32:
                s = _torch_in_scan(step, ctx, label, device, goal)
                in_scan.append(s)
                summary.append([f"policy torch {label}", "loop step", s["us_per_step"], "us"])
        except Exception as err:  # noqa: BLE001
            errors[label] = f"{type(err).__name__}: {err}"[:2000]
            ctx.log(f"  torch {label} failed: {errors[label][:300]}")
    _set_torch_precision(False)
    return {
        "env": _jax_env(),
        "torch": torch.__version__,
        "device": str(device),
        "rows": rows,
        "in_scan": in_scan,
        "errors": errors,
        "summary": summary,
    }


@part("policy_torch_compile", 200, "PyTorch rollout with the torch.func step under torch.compile, per B")
def part_policy_torch_compile(ctx: Context) -> dict:
    import torch

    from benchmarks.reference_torch import policy as tpolicy

    _set_torch_precision(False)
    device = _torch_device()
    model = _torch_siren(ctx, device)
    goal = torch.tensor([0.5, 0.5, 0.5], device=device)
    rows, errors, summary = [], {}, []
    for batch in _policy_sizes(ctx):
        label = "compile(func) highest"
        if ctx.left() < 30:
            errors[f"B={batch}"] = "skipped: part time budget spent"
            continue
        try:
            torch._dynamo.reset()
            step = tpolicy.make_step(model, goal, dt=0.01, grad_mode="func", compile=True)
            got = _policy_rows_torch(step, ctx, label, [batch], device, goal)
            rows += got
            summary += [
                [f"policy torch {label}", f"B={r['batch']}", r["state_steps_per_s"], "state-steps/s"] for r in got
            ]
            ctx.save_partial({"rows": rows, "errors": errors, "summary": summary})
        except Exception as err:  # noqa: BLE001
            errors[f"B={batch}"] = f"{type(err).__name__}: {err}"[:2000]
            ctx.log(f"  torch compile B={batch} failed: {errors[f'B={batch}'][:300]}")
            summary.append([f"policy torch {label}", f"B={batch}", "error", ""])
    return {
        "env": _jax_env(),
        "torch": torch.__version__,
        "device": str(device),
        "rows": rows,
        "errors": errors,
        "summary": summary,
    }


@part(
    "arm",
    160,
    "Panda whole-arm arm-steps/s at B >= 16384, compile s, one compile per power-of-two bucket; chain and mjx kinematics",
)
def part_arm(ctx: Context) -> dict:
    import jax.numpy as jnp
    import numpy as np

    from _common import bucketed_arm_rollout, time_calls
    from vger_jax.arm import ArmConfig, load_arm, make_controller
    from vger_jax.arm import rollout as arm_rollout_module
    from vger_jax.policy import PolicyConfig, make_policy
    from vger_jax.udf.siren_grad import fused_udf

    arm = load_arm("panda")
    sizes = [8, 6, 32] if ctx.quick else [16384, 12000, 65536]  # 12000 shares 16384's compile
    steps = 3 if ctx.quick else 100
    rows, errors, summary = [], {}, []
    # (batch, max bucket): B = 65536 first in calls of 16384 rows (16384's compile serves it),
    # then in one call with its own compile, as on 2026-12-15
    chunked = (sizes[-1], sizes[0])
    # (label, field, batches, kinematics); the default kinematics' rows keep their labels of
    # earlier runs (those ran "mjx", the default before 2026-12-25; their rows have no "kinematics")
    variants = (
        ("library field", lambda: _paper_udf(ctx), [sizes[0], sizes[1], chunked, sizes[2]], arm.kinematics),
        ("fused field", lambda: fused_udf(_paper_udf(ctx)), sizes[:2], arm.kinematics),
        ("fused field tf32x3 (not highest)", lambda: fused_udf(_paper_udf(ctx, "tf32x3")), sizes[:1], arm.kinematics),
        ("library field, mjx kinematics", lambda: _paper_udf(ctx), sizes[:1], "mjx"),
    )
    for label, make_field, batches, kinematics in variants:
        if "tf32x3" in label and _backend() == "cpu":
            errors[label] = "skipped: multi-pass dot algorithms are not supported by XLA:CPU"
            continue
        variant_arm = arm.with_kinematics(kinematics)
        policy = make_policy(make_field(), jnp.array([0.4, 0.2, 0.4]), config=PolicyConfig(gain=2.0, max_speed=0.5))
        controller = make_controller(policy, ArmConfig(avoidance="whole_arm"))
        for item in batches:
            batch, maximum = item if isinstance(item, tuple) else (item, None)
            tag = f"B={batch}" + (f" in calls of {maximum}" if maximum else "")
            if ctx.left() < 40:
                errors[f"{label} {tag}"] = "skipped: part time budget spent"
                continue
            try:
                rng = np.random.default_rng(0)
                lo, hi = np.asarray(arm.q_lower), np.asarray(arm.q_upper)
                q0 = jnp.asarray(
                    rng.uniform(lo + 0.05 * (hi - lo), hi - 0.05 * (hi - lo), (batch, arm.n_joints)), jnp.float32
                )
                traces = arm_rollout_module._TRACE_COUNT[0]
                run = lambda: (
                    bucketed_arm_rollout(
                        variant_arm, controller, q0, maximum=maximum, steps=steps, dt=0.01, record_spheres=False
                    ).joints
                )
                first, best, median = time_calls(run, 2 if ctx.quick else 3)
                row = {
                    "variant": label,
                    "kinematics": variant_arm.kinematics,
                    "avoidance": "whole_arm",
                    "batch": batch,
                    "bucket": int(maximum or 2 ** math.ceil(math.log2(batch))),
                    "calls": -(-batch // maximum) if maximum else 1,
                    "steps": steps,
                    "first_call_s": first,
                    "compile_s": max(first - median, 0.0),
                    "new_traces": arm_rollout_module._TRACE_COUNT[0] - traces,
                    "best_s": best,
                    "median_s": median,
                    "arm_steps_per_s": batch * steps / best,
                    "arm_steps_per_s_median": batch * steps / median,
                }
                rows.append(row)
                ctx.log(
                    f"  arm {label} {tag} (bucket {row['bucket']}): {row['arm_steps_per_s'] / 1e6:.2f} M arm-steps/s, "
                    f"first call {first:.1f} s, compile {row['compile_s']:.1f} s, new traces {row['new_traces']}"
                )
                summary += [
                    [f"arm {label}", f"{tag} arm-steps/s", row["arm_steps_per_s"], ""],
                    [f"arm {label}", f"{tag} compile s", row["compile_s"], "s"],
                ]
                ctx.save_partial({"rows": rows, "errors": errors, "summary": summary})
            except Exception as err:  # noqa: BLE001
                errors[f"{label} {tag}"] = f"{type(err).__name__}: {err}"[:2000]
                ctx.log(f"  arm {label} {tag} failed: {errors[f'{label} {tag}'][:300]}")
    return {
        "env": _jax_env(),
        "arm": {"model": "panda", "joints": arm.n_joints, "spheres": arm.n_spheres, "kinematics": arm.kinematics},
        "field_points_per_arm_step": arm.n_spheres + 1,
        "rows": rows,
        "errors": errors,
        "summary": summary,
    }


@part("guidance", 150, "experiments/bench_guidance.py: guidance build on a 64^3 grid, each eikonal solver that runs")
def part_guidance(ctx: Context) -> dict:
    """bench_guidance's main with ``--solver all``: the jitted solver (the only one on a machine
    without scikit-fmm, and auto's pick on a GPU) and scikit-fmm (host) where it imports; grid
    evaluation, solve, node gradients timed apart."""
    path = HERE / "bench_guidance.py"
    if not path.is_file():
        return {"status": "skipped", "reason": "experiments/bench_guidance.py is not in this checkout"}
    import bench_guidance

    if hasattr(bench_guidance, "gpu_part"):
        return bench_guidance.gpu_part(ctx)
    out = ctx.out / f"guidance_raw{'.' + ctx.tag if ctx.tag else ''}.json"
    args = ["--out", str(out), "--solver", "all", "--label", os.environ.get("GPU_ALL_LABEL", "")]
    result = bench_guidance.main(args + (["--quick"] if ctx.quick else []))
    summary = []
    for name, row in (result.get("rows", {}) if isinstance(result, dict) else {}).items():
        summary.append([f"guidance {name}", "grid s", row["grid_s_best"], "s"])
        for solver, r in row.get("by_solver", {}).items():
            what = f"guidance {name} {solver}"
            summary.append([what, "solve s", r["solve_s"], "s"])
            summary.append([what, "gradients s", r["gradient_s"], "s"])
            summary.append([what, "map s", r["map_s_best"], "s"])
            summary.append([what, "grid + map s", row["grid_s_best"] + r["map_s_best"], "s"])
            summary.append([what, "solve compile s", r["solve_compile_s"], "s"])
    return {
        "env": _jax_env(),
        "result": result if isinstance(result, dict) else None,
        "raw_json": str(out),
        "summary": summary,
    }


def _paper_parts() -> dict:
    """gpu_paper.PARTS (name -> fn(ctx) -> dict) if experiments/gpu_paper.py exists, else {}."""
    if not (HERE / "gpu_paper.py").is_file():
        return {}
    import gpu_paper

    parts = getattr(gpu_paper, "PARTS", None)
    if isinstance(parts, dict):
        return dict(parts)
    if hasattr(gpu_paper, "main"):
        return {"paper": lambda ctx: gpu_paper.main(["--out", str(ctx.out)] + (["--quick"] if ctx.quick else []))}
    return {}


@part("paper", 400, "the parts of experiments/gpu_paper.py (paper-recipe experiments), if present")
def part_paper(ctx: Context) -> dict:
    if not (HERE / "gpu_paper.py").is_file():
        return {"status": "skipped", "reason": "experiments/gpu_paper.py is not in this checkout"}
    parts = _paper_parts()
    if not parts:
        return {"status": "skipped", "reason": "experiments/gpu_paper.py has neither PARTS nor main"}
    results = {}
    for name, fn in parts.items():
        try:
            results[name] = {"status": "ok", "result": fn(ctx)}
        except Exception as err:  # noqa: BLE001
            results[name] = {
                "status": "error",
                "error": f"{type(err).__name__}: {err}"[:3000],
                "traceback_tail": traceback.format_exc()[-3000:],
            }
    return {
        "env": _jax_env(),
        "parts": results,
        "summary": [["paper", name, r["status"], ""] for name, r in results.items()],
    }


@part("selftest_error", 5, "always fails (checks that a failing part is recorded and the others still run)")
def part_selftest_error(ctx: Context) -> dict:
    raise RuntimeError("selftest_error: this part fails on purpose")


@part("selftest_timeout", 5, "saves one row, then outlives its timeout (checks that finished rows are kept)")
def part_selftest_timeout(ctx: Context) -> dict:
    rows = [{"variant": "kept", "value": 1.0}]
    ctx.save_partial({"rows": rows, "summary": [["selftest", "kept", 1.0, ""]]})
    time.sleep(600)
    return {"rows": rows}


# --- running parts ---------------------------------------------------------------------------


def _json_default(o):
    import numpy as np

    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return repr(o)


def _write_json(path: Path, payload: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(payload, indent=1, default=_json_default, allow_nan=True))
    os.replace(tmp, path)


def split_name(name: str) -> tuple[str, str | None]:
    base, _, tag = name.partition(".")
    return base, (tag or None)


def _status_of(result: dict) -> str:
    """ok; partial when some measurements failed; skipped / error when none ran."""
    errors = result.get("errors") or {}
    rows = result.get("rows")
    failed = {k: v for k, v in errors.items() if not str(v).startswith("skipped")}
    if rows is not None and not rows and errors:
        return "error" if failed else "skipped"
    return "partial" if failed else "ok"


def run_one(name: str, out: Path, quick: bool, budget_s: float) -> dict:
    """Runs part ``name`` here and writes ``out/<name>.json``; never raises."""
    base, tag = split_name(name)
    record = {
        "part": name,
        "quick": quick,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "tag": tag,
        "started_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()),
    }
    ctx = Context(quick, out, tag, budget_s)
    ctx.name = name
    ctx.log(f"part {name} ({PARTS.get(base, {}).get('description', '?')})")
    try:
        if base not in PARTS:
            raise KeyError(f"unknown part {base!r}; --list shows the parts")
        if tag is not None and tag not in FLAG_SETS:
            raise KeyError(f"unknown flag set {tag!r}; known: {sorted(FLAG_SETS)}")
        result = PARTS[base]["fn"](ctx) or {}
        if not isinstance(result, dict):
            result = {"result": result}
        record["status"] = result.pop("status", None) or _status_of(result)
        record.update(result)
    except Exception as err:  # noqa: BLE001
        record["status"] = "error"
        record["error"] = f"{type(err).__name__}: {err}"[:4000]
        record["traceback"] = traceback.format_exc()[-6000:]
        ctx.log(f"part {name} FAILED: {record['error'][:500]}")
    record["wall_s"] = ctx.elapsed()
    record["open3d_imported"] = "open3d" in sys.modules
    _write_json(out / f"{name}.json", record)
    return record


def merge_xla_flags(existing: str, extra: str) -> str:
    """``existing`` XLA_FLAGS with ``extra``'s flags added, each replacing any value of the same
    flag already there (``import vger_jax`` adds ``--xla_gpu_enable_triton_gemm=false``)."""
    names = {f.split("=", 1)[0] for f in extra.split()}
    kept = [f for f in existing.split() if f.split("=", 1)[0] not in names]
    return " ".join([*kept, *extra.split()])


def run_subprocess(name: str, out: Path, quick: bool, timeout_s: float) -> dict:
    base, tag = split_name(name)
    cmd = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--run-one",
        name,
        "--out",
        str(out),
        "--part-budget-s",
        str(max(timeout_s - 10, 5)),
    ]
    if quick:
        cmd.append("--quick")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    if tag in FLAG_SETS:
        env["XLA_FLAGS"] = merge_xla_flags(env.get("XLA_FLAGS", ""), FLAG_SETS[tag])
    path = out / f"{name}.json"
    if path.exists():
        path.unlink()
    t0 = time.perf_counter()
    tail = ""
    try:
        proc = subprocess.run(cmd, env=env, timeout=timeout_s, stdout=None, stderr=subprocess.PIPE, text=True)
        tail = (proc.stderr or "")[-4000:]
        if proc.stderr:
            sys.stderr.write(proc.stderr[-4000:])
        rc = proc.returncode
    except subprocess.TimeoutExpired as err:
        rc = "timeout"
        tail = (
            (err.stderr or b"")[-4000:].decode(errors="replace")
            if isinstance(err.stderr, bytes)
            else str(err.stderr or "")[-4000:]
        )
    if path.exists():
        try:
            rec = json.loads(path.read_text())
            if rec.get("status") == "incomplete":
                rec["status"] = "partial"
                rec["error"] = f"the part ended (rc {rc}) before finishing; the rows it finished are kept"
                rec["stderr_tail"] = tail
                _write_json(path, rec)
            return rec
        except json.JSONDecodeError:
            pass
    record = {
        "part": name,
        "status": "error",
        "error": f"subprocess ended (rc {rc}) without writing its JSON",
        "stderr_tail": tail,
        "wall_s": time.perf_counter() - t0,
        "quick": quick,
    }
    _write_json(path, record)
    return record


def expand(names: list[str]) -> list[str]:
    out = []
    for n in names:
        out += GROUPS.get(n, [n])
    return out


def _fmt(v) -> str:
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        a = abs(v)
        if a >= 1e6:
            return f"{v / 1e6:.2f} M"
        if a >= 100:
            return f"{v:.0f}"
        return f"{v:.4g}"
    return str(v)


def table(records: list[dict]) -> str:
    lines = ["| part | status | what | metric | value | unit |", "|---|---|---|---|---|---|"]
    for r in records:
        status = r.get("status", "?")
        rows = r.get("summary") or []
        if not rows:
            why = r.get("error") or r.get("reason") or ""
            lines.append(f"| {r.get('part')} | {status} | {str(why)[:100].replace('|', '/')} | | | |")
        for row in rows:
            what, metric, value, unit = (list(row) + ["", "", "", ""])[:4]
            lines.append(f"| {r.get('part')} | {status} | {what} | {metric} | {_fmt(value)} | {unit} |")
    return "\n".join(lines) + "\n"


def _is_highest(variant: str) -> bool:
    """A row at float32 with highest-precision matmuls: the only rows a ratio compares (a
    "tf32x3 (3-pass TF32, not highest)" or a TF32 row is not one)."""
    v = variant.lower()
    return "highest" in v and "not highest" not in v and "tf32" not in v and "bf16" not in v


def ratios(records: list[dict]) -> list[str]:
    """Ours / torch at each B and UDF steps/s ratios, from the records of this run."""
    by = {r.get("part"): r for r in records}
    lines = []
    ours = [x for x in by.get("policy_ours", {}).get("rows", []) if _is_highest(x["variant"])]
    torch_rows = by.get("policy_torch", {}).get("rows", []) + by.get("policy_torch_compile", {}).get("rows", [])
    for batch in sorted({x["batch"] for x in ours}):
        best_ours = max((x for x in ours if x["batch"] == batch), key=lambda x: x["state_steps_per_s"])
        ref = [x for x in torch_rows if x["batch"] == batch and _is_highest(x["variant"])]
        if ref:
            best_ref = max(ref, key=lambda x: x["state_steps_per_s"])
            lines.append(
                f"policy B={batch}: ours {best_ours['variant']} {best_ours['state_steps_per_s'] / 1e6:.2f} M / torch "
                f"{best_ref['variant']} {best_ref['state_steps_per_s'] / 1e6:.2f} M = "
                f"{best_ours['state_steps_per_s'] / best_ref['state_steps_per_s']:.2f}x"
            )
    torch_udf = [x for x in by.get("udf_torch", {}).get("rows", []) if x.get("steps_per_s")]
    eager = [x for x in torch_udf if x.get("mode") == "eager" and x.get("targets", "cdist_direct") == "fast"]
    eager = eager or [x for x in torch_udf if x.get("mode") == "eager"]
    best_ref = max(torch_udf, key=lambda x: x["steps_per_s"]) if torch_udf else None
    if eager:
        ref = eager[0]["steps_per_s"]
        ref_name = f"torch eager ({eager[0].get('targets', 'cdist_direct')} targets)"
        cands = []
        if by.get("udf_ours", {}).get("fit_udf"):
            cands.append(("fit_udf", by["udf_ours"]["fit_udf"]["steps_per_s"]))
        cands += [(x["variant"], x["steps_per_s"]) for x in by.get("udf_fused", {}).get("rows", [])]
        for label, v in cands:
            line = f"udf {label}: {v:.0f} steps/s / {ref_name} {ref:.0f} = {v / ref:.2f}x"
            if best_ref is not None and best_ref is not eager[0]:
                b = best_ref["steps_per_s"]
                line += f"; / best torch ({best_ref['mode']}, {best_ref.get('targets')} targets) {b:.0f} = {v / b:.2f}x"
            lines.append(line)
    return lines


def table_from(folders: list[Path], out: Path) -> list[dict]:
    """The table and ratios over the part JSON files of ``folders`` (run nothing), written to
    ``out / "gpu_all_table.md"``; the part order is the registry's."""
    found: dict[str, dict] = {}
    for folder in folders:
        if not folder.is_dir():
            raise SystemExit(f"--table-from: {folder} is not a folder")
        for p in sorted(folder.glob("*.json")):
            try:
                rec = json.loads(p.read_text())
            except json.JSONDecodeError as e:
                raise SystemExit(f"--table-from: {p} is not valid JSON ({e})") from e
            if isinstance(rec, dict) and rec.get("part") == p.stem:
                found[p.stem] = rec
    if not found:
        raise SystemExit(f"--table-from: no part JSON files in {', '.join(map(str, folders))}")
    order = {name: i for i, name in enumerate(PARTS)}
    records = sorted(found.values(), key=lambda r: (order.get(split_name(r["part"])[0], len(order)), r["part"]))
    extra = ratios(records)
    text = table(records) + ("\n" + "\n".join(extra) + "\n" if extra else "")
    out.mkdir(parents=True, exist_ok=True)
    (out / "gpu_all_table.md").write_text(text)
    print(text, flush=True)
    return records


def main(argv=None) -> list[dict]:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--out",
        type=Path,
        default=Path(os.environ.get("OUT", "results")) / "gpu_all",
        help="folder of the per-part JSON files (default $OUT/gpu_all)",
    )
    parser.add_argument("--part", nargs="+", default=None, help="parts or groups to run (default: all)")
    parser.add_argument("--quick", action="store_true", help="tiny configs (a CPU smoke test)")
    parser.add_argument("--inline", action="store_true", help="run the parts in this process (no subprocesses)")
    parser.add_argument("--budget-s", type=float, default=530.0, help="wall-clock budget of the whole run")
    parser.add_argument(
        "--bundle", type=Path, default=None, help="also pack the JSON files and the table into this .tar.gz"
    )
    parser.add_argument("--xla-flags", default=None, help="extra XLA_FLAGS for this process (read before jax starts)")
    parser.add_argument(
        "--label", default=None, help="provenance recorded in every JSON, e.g. the commit (no git on the device)"
    )
    parser.add_argument("--list", action="store_true", help="list the parts and groups and exit")
    parser.add_argument(
        "--table-from",
        type=Path,
        nargs="+",
        default=None,
        metavar="DIR",
        help="run nothing: rebuild gpu_all_table.md (rows and ratios) in --out from the part JSON files "
        "of these folders (several calls of one session; a later folder's file of the same part wins)",
    )
    parser.add_argument("--run-one", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--part-budget-s", type=float, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.label:
        os.environ["GPU_ALL_LABEL"] = args.label
    if args.xla_flags and "jax" in sys.modules and args.xla_flags not in os.environ.get("XLA_FLAGS", ""):
        print("warning: --xla-flags given after jax was imported; they may not apply", file=sys.stderr)
    import vger_jax  # noqa: F401  (the project's XLA flags before jax starts)

    if args.list:
        for name, p in PARTS.items():
            print(f"{name:22s} ~{p['estimate_s']:4.0f} s  {p['description']}")
        for g, names in GROUPS.items():
            print(f"group {g}: {' '.join(names)} (~{sum(PARTS[split_name(n)[0]]['estimate_s'] for n in names):.0f} s)")
        print(f"flag sets (NAME.SET): {FLAG_SETS}")
        return []
    if args.run_one:
        return [run_one(args.run_one, args.out, args.quick, args.part_budget_s or args.budget_s)]
    if args.table_from:
        return table_from(args.table_from, args.out)

    names = expand(args.part or [n for n in PARTS if not n.startswith("selftest")])
    start = time.perf_counter()
    records = []
    for name in names:
        left = args.budget_s - (time.perf_counter() - start)
        estimate = PARTS.get(split_name(name)[0], {}).get("estimate_s", 60)
        if left < min(estimate * 0.5, 60) and not args.quick:
            rec = {
                "part": name,
                "status": "skipped",
                "reason": f"run budget: {left:.0f} s left, part needs ~{estimate:.0f} s",
            }
            _write_json(args.out / f"{name}.json", rec)
            records.append(rec)
            print(f"skipping {name}: {rec['reason']}", flush=True)
            continue
        timeout = max(left, 10)
        if args.inline:
            records.append(run_one(name, args.out, args.quick, timeout))
        else:
            records.append(run_subprocess(name, args.out, args.quick, timeout))
    md = table(records)
    extra = ratios(records)
    text = md + ("\n" + "\n".join(extra) + "\n" if extra else "")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "gpu_all_table.md").write_text(text)
    if args.bundle:
        args.bundle.parent.mkdir(parents=True, exist_ok=True)
        with tarfile.open(args.bundle, "w:gz") as tar:
            for name in names:
                p = args.out / f"{name}.json"
                if p.exists():
                    tar.add(p, arcname=p.name)
            tar.add(args.out / "gpu_all_table.md", arcname="gpu_all_table.md")
    print("\n" + text, flush=True)
    return records


if __name__ == "__main__":
    main()
