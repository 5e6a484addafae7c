"""The public surface: every name in __all__ imports, and the light-import promises hold."""

import subprocess
import sys

import vger_jax


def test_every_public_name_resolves():
    missing = [n for n in vger_jax.__all__ if not hasattr(vger_jax, n)]
    assert not missing
    assert len(set(vger_jax.__all__)) == len(vger_jax.__all__)


def test_import_needs_neither_torch_nor_open3d_and_leaves_the_xla_flags():
    code = (
        "import os, sys; os.environ.pop('XLA_FLAGS', None); import vger_jax; "
        "print('torch' in sys.modules, 'open3d' in sys.modules, 'matplotlib' in sys.modules, 'mujoco' in sys.modules, "
        "'xla_cpu_use_fusion_emitters' in os.environ.get('XLA_FLAGS', ''))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "False", "False", "False", "False"]


def test_user_xla_flag_choice_is_kept():
    code = (
        "import os; os.environ['XLA_FLAGS'] = '--xla_cpu_use_fusion_emitters=true'; import vger_jax; "
        "print(os.environ['XLA_FLAGS'])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "--xla_cpu_use_fusion_emitters=true --xla_gpu_enable_triton_gemm=false"  # the GPU GEMM flag is added


def test_flag_is_not_set_for_a_jaxlib_that_no_longer_knows_it(monkeypatch):
    """jaxlib 0.11 dropped --xla_cpu_use_fusion_emitters and XLA aborts on unknown flags."""
    import importlib.metadata

    from vger_jax import _env

    monkeypatch.delenv("XLA_FLAGS", raising=False)
    monkeypatch.setattr(importlib.metadata, "version", lambda name: "0.11.2")
    assert _env.configure_xla_flags(arm=True) is False
    assert "xla_cpu_use_fusion_emitters" not in __import__("os").environ.get("XLA_FLAGS", "")
    monkeypatch.setattr(importlib.metadata, "version", lambda name: "0.10.2")
    monkeypatch.setattr(_env, "_jax_backends_initialised", lambda: False)
    assert _env.configure_xla_flags() is False  # only the arm asks for it
    assert _env.configure_xla_flags(arm=True) is True
    assert "xla_cpu_use_fusion_emitters=false" in __import__("os").environ["XLA_FLAGS"]
