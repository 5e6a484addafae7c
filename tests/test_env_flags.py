"""MJX's CPU XLA flag is confined to processes that run the arm; the GPU GEMM flag comes with
import vger_jax (vger_jax._env)."""

import subprocess
import sys

import pytest


def _run(code: str, env_flags: str | None = None) -> list[str]:
    prefix = "import os; " + (
        f"os.environ['XLA_FLAGS'] = {env_flags!r}; " if env_flags is not None else "os.environ.pop('XLA_FLAGS', None); "
    )
    done = subprocess.run(
        [sys.executable, "-W", "always", "-c", prefix + code], capture_output=True, text=True, check=True
    )
    return done.stdout.split() + (["WARNED"] if "comes too late" in done.stderr else [])


def test_loading_the_arm_sets_the_flag_before_jax_computes():
    out = _run(
        "import vger_jax, vger_jax.arm; a = os.environ.get('XLA_FLAGS', ''); "
        "vger_jax.arm.load_arm('planar3'); "
        "import jax; jax.numpy.zeros(1).block_until_ready(); "
        "print(repr(a), os.environ['XLA_FLAGS'])"
    )
    # import vger_jax adds only the GPU GEMM flag; the arm adds MJX's CPU flag
    assert out == [
        "'--xla_gpu_enable_triton_gemm=false'",
        "--xla_gpu_enable_triton_gemm=false",
        "--xla_cpu_use_fusion_emitters=false",
    ]


def test_too_late_is_said_and_a_user_choice_kept():
    out = _run(
        "import vger_jax, jax; jax.numpy.zeros(1).block_until_ready(); import vger_jax.arm; "
        "vger_jax.arm.load_arm('planar3'); "
        "print('xla_cpu_use_fusion_emitters' in os.environ.get('XLA_FLAGS', ''))"
    )
    assert out == ["False", "WARNED"]
    out = _run(
        "import vger_jax.arm; vger_jax.arm.load_arm('planar3'); print(os.environ['XLA_FLAGS'])",
        env_flags="--xla_cpu_use_fusion_emitters=true",
    )
    assert out == ["--xla_cpu_use_fusion_emitters=true", "--xla_gpu_enable_triton_gemm=false"]


def test_gpu_gemm_flag_at_import_unless_chosen_or_too_late():
    """cuBLAS GEMMs on an NVIDIA GPU (vger_jax._env.GPU_XLA_FLAG): added by import vger_jax; a
    user's value is kept; after jax has initialised its backend nothing changes."""
    assert _run("import vger_jax; print(os.environ['XLA_FLAGS'])") == ["--xla_gpu_enable_triton_gemm=false"]
    kept = _run("import vger_jax; print(os.environ['XLA_FLAGS'])", env_flags="--xla_gpu_enable_triton_gemm=true")
    assert kept == ["--xla_gpu_enable_triton_gemm=true"]
    late = _run(
        "import jax; jax.numpy.zeros(1).block_until_ready(); import vger_jax; "
        "print(repr(os.environ.get('XLA_FLAGS', '')))"
    )
    assert late == ["''"]


def test_run_pipeline_with_the_arm_sets_it(monkeypatch):
    import importlib
    import importlib.metadata

    from vger_jax import _env, pipeline

    monkeypatch.delenv("XLA_FLAGS", raising=False)
    monkeypatch.setattr(importlib.metadata, "version", lambda name: "0.10.2")
    monkeypatch.setattr(_env, "_jax_backends_initialised", lambda: False)

    class Stub:
        def __init__(self, *args, **kwargs):
            pass

        def run_all(self):
            return {}

    monkeypatch.setattr(importlib.import_module("vger_jax.pipeline.run"), "Pipeline", Stub)
    pipeline.run_pipeline(None, "unused", pipeline.RunSettings(scene="table"))
    assert "xla_cpu_use_fusion_emitters" not in __import__("os").environ.get("XLA_FLAGS", "")
    with pytest.raises(pipeline.PipelineError):  # the arm needs a synthetic scene; settings check first
        pipeline.RunSettings(run_arm=True)
    settings = pipeline.RunSettings(scene="table", run_arm=True)
    pipeline.run_pipeline(None, "unused", settings)
    assert "xla_cpu_use_fusion_emitters=false" in __import__("os").environ["XLA_FLAGS"]
