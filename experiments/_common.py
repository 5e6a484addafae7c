"""What the experiment scripts share: provenance, Markdown tables, atomic result files."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

SYNTHETIC_BANNER = (
    "All numbers are SYNTHETIC: the video is rendered from a known scene and the reconstructors "
    "use its exact depth (with an error model for the monocular baseline). They are not results "
    "of Seva, DUSt3R, VGGT or DepthAnything-V2."
)


def cpu_model() -> str | None:
    """The processor's model name (Linux /proc/cpuinfo), None where it cannot be read."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def git_commit(repo: Path | None = None) -> str:
    """The checkout's commit (short hash, "+dirty" when the tree differs), or why not."""
    repo = repo or Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=repo, capture_output=True, text=True, timeout=10
        )
        if head.returncode != 0:
            return "no commit yet"
        dirty = subprocess.run(["git", "status", "--porcelain"], cwd=repo, capture_output=True, text=True, timeout=10)
        return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.TimeoutExpired):
        return "unknown (git unavailable)"


def environment() -> dict:
    """Where the numbers were measured."""
    import jax

    return {
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jax_backend": jax.default_backend(),
        "device": str(jax.devices()[0]),
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "argv": sys.argv,
    }


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """A GitHub Markdown table; floats with 4 significant decimals."""

    def cell(v) -> str:
        if isinstance(v, float):
            return f"{v:.4f}"
        return str(v)

    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def write_results(out: Path, stem: str, payload: dict, markdown: str) -> tuple[Path, Path]:
    """Writes ``stem.json`` and ``stem.md`` into ``out`` atomically."""
    from vger_jax.storage import atomic_write_json, atomic_write_text

    out.mkdir(parents=True, exist_ok=True)
    return atomic_write_json(out / f"{stem}.json", payload), atomic_write_text(out / f"{stem}.md", markdown)


class Stopwatch:
    """Wall time since construction, seconds."""

    def __init__(self):
        self.start = time.perf_counter()

    def __call__(self) -> float:
        return time.perf_counter() - self.start


def time_calls(fn, repeats: int) -> tuple[float, float, float]:
    """(first call s, best s, median s) of ``fn()``, each call blocked until ready: the first
    call compiles, the next ``repeats`` are timed."""
    import jax
    import numpy as np

    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return first, min(times), float(np.median(times))


def save_world_trajectories(path: Path, case, evaluation: dict) -> Path:
    """Writes the starts, goals, task index and every field's trajectories of an
    ``evaluate_trajectories``-style ``evaluation`` (normalised units) in the scene's world
    frame to ``path`` (NPZ, atomic); "/" in a label becomes "__"."""
    from vger_jax.storage import atomic_save_npz

    sim = case.similarity
    arrays = {
        "starts": sim.to_world(evaluation["starts"]),
        "goals": sim.to_world(evaluation["goals"]),
        "task": evaluation["task"],
    }
    for label, e in evaluation.items():
        if isinstance(e, dict):
            arrays[label.replace("/", "__")] = sim.to_world(e["trajectories"])
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_save_npz(path, **arrays)


def bucket_size(batch: int, minimum: int = 1) -> int:
    """The power of two >= max(batch, minimum): the batch a bucketed call compiles for."""
    if batch < 1:
        raise ValueError(f"batch must be >= 1, got {batch}")
    return 1 << (max(batch, minimum) - 1).bit_length()


def bucketed_arm_rollout(arm, controller, q0, *, minimum: int = 1, maximum: int | None = None, **kwargs):
    """``vger_jax.arm.arm_rollout`` on q0 (B, n) padded to ``bucket_size(B)`` rows (copies of
    the first start), cut back to B: every batch size of a bucket shares one compile. The
    padded rows are independent rollouts (vmap), so the first B rows are those of an unpadded
    call.

    ``maximum`` (a power of two): batches larger than it run as consecutive calls of
    ``maximum`` rows (the last one padded), so every B >= maximum shares that one compile
    (the arm's rate at 16 384 is within a few per cent of 65 536's on an H100, BENCHMARKS.md)."""
    import jax
    import jax.numpy as jnp

    from vger_jax.arm import arm_rollout

    q0 = jnp.asarray(q0)
    if q0.ndim != 2:
        raise ValueError(f"bucketed_arm_rollout needs starts (B, n), got shape {q0.shape}")
    batch = q0.shape[0]
    if maximum is not None:
        if maximum < 1 or maximum & (maximum - 1):
            raise ValueError(f"maximum must be a power of two, got {maximum}")
        if batch > maximum:
            parts = [
                bucketed_arm_rollout(arm, controller, q0[i : i + maximum], minimum=maximum, **kwargs)
                for i in range(0, batch, maximum)
            ]
            return jax.tree.map(lambda *a: jnp.concatenate(a), *parts)
    size = bucket_size(batch, minimum)
    padded = jnp.concatenate([q0, jnp.broadcast_to(q0[:1], (size - batch, q0.shape[1]))]) if size > batch else q0
    result = arm_rollout(arm, controller, padded, **kwargs)
    return jax.tree.map(lambda a: a[:batch], result)
