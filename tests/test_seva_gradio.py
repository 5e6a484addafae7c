"""Seva's module-level `import gradio` is met by a stand-in only while the adapter imports seva,
tested against a fake upstream package laid out like stable-virtual-camera's; and its MP4 copies skipped."""

import sys
import types

import pytest

from vger_jax.host import adapters
from vger_jax.host.adapters import seva as seva_adapter

# seva/sampling.py's use of gradio, as upstream has it: a module-level import and `gr.Progress`
# in annotations evaluated when the class body runs (no `from __future__ import annotations`).
FAKE_SAMPLING = """
import gradio as gr

class GradioTrackedSampler(object):
    def possibly_update_pbar(self, global_pbar: gr.Progress | None):
        if global_pbar is not None:
            global_pbar.update()
        return True

class DiscreteDenoiser:
    def __init__(self, num_idx=1000, device="cuda"):
        self.num_idx = num_idx
"""


def _fake_seva(root):
    pkg = root / "seva"
    (pkg / "modules").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "modules" / "__init__.py").write_text("")
    (pkg / "sampling.py").write_text(FAKE_SAMPLING)
    (pkg / "eval.py").write_text("from seva.sampling import DiscreteDenoiser, GradioTrackedSampler\n")
    for name in ("geometry.py", "utils.py", "model.py", "modules/autoencoder.py", "modules/conditioner.py"):
        (pkg / name).write_text("")
    return root


def _weights(tmp_path):
    (tmp_path / "modelv1.1.safetensors").write_bytes(b"x")
    (tmp_path / "clip.bin").write_bytes(b"x")
    vae = tmp_path / "vae"
    vae.mkdir()
    (vae / "config.json").write_text("{}")
    (vae / "diffusion_pytorch_model.safetensors").write_bytes(b"x")
    return tmp_path / "modelv1.1.safetensors", vae, tmp_path / "clip.bin"


@pytest.fixture
def isolated(monkeypatch, tmp_path):
    for name in ("HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setitem(sys.modules, "torch", types.ModuleType("torch"))
    for name in list(sys.modules):
        if name == "seva" or name.startswith("seva."):
            monkeypatch.delitem(sys.modules, name)
    monkeypatch.setattr(sys, "path", list(sys.path))
    yield monkeypatch
    for name in list(sys.modules):
        if name == "seva" or name.startswith("seva."):
            del sys.modules[name]


def test_seva_imports_without_gradio(tmp_path, isolated):
    isolated.setitem(sys.modules, "gradio", None)  # gradio absent: `import gradio` would fail
    repo = _fake_seva(tmp_path / "upstream")
    gen = adapters.SevaGenerator(*_weights(tmp_path), repo=repo)
    mods = gen._modules()
    # seva.sampling ran its module-level import and its annotations against the stand-in ...
    assert mods.sampling.gr.__vger_stand_in__ is True
    assert mods.sampling.GradioTrackedSampler().possibly_update_pbar(None) is True
    assert mods.eval.DiscreteDenoiser is mods.sampling.DiscreteDenoiser
    # ... which is gone from sys.modules afterwards: the process still has no gradio.
    assert sys.modules["gradio"] is None
    with pytest.raises(RuntimeError, match="stand-in"):
        mods.sampling.gr.Progress()


def test_gradio_stand_in_restores_and_defers_to_a_real_gradio(isolated):
    isolated.delitem(sys.modules, "gradio", raising=False)
    isolated.setattr(seva_adapter.importlib.util, "find_spec", lambda name: None)
    with seva_adapter.gradio_stand_in() as used:
        assert used is True and sys.modules["gradio"].__vger_stand_in__
    assert "gradio" not in sys.modules
    real = types.ModuleType("gradio")
    isolated.setitem(sys.modules, "gradio", real)
    with seva_adapter.gradio_stand_in() as used:
        assert used is False and sys.modules["gradio"] is real
    assert sys.modules["gradio"] is real


def test_seva_without_upstream_still_names_the_install(tmp_path, isolated):
    isolated.setitem(sys.modules, "seva", None)
    gen = adapters.SevaGenerator(*_weights(tmp_path))
    with pytest.raises(adapters.MissingPackageError, match="stable-virtual-camera.*gradio.*stands in"):
        gen._modules()


def test_seva_mp4_copies_are_skipped_and_pngs_written(tmp_path):
    """seva.eval.save_output writes an MP4 (imageio's ffmpeg plugin) and one PNG per frame; under
    without_mp4_writes only the PNGs reach imageio, and seva.eval's `iio` is put back after."""
    calls = []
    iio = types.SimpleNamespace(imwrite=lambda uri, image, **kw: calls.append((str(uri), kw)), imread=lambda u: u)
    eval_module = types.SimpleNamespace(iio=iio)
    with seva_adapter.without_mp4_writes(eval_module) as proxy:
        eval_module.iio.imwrite(tmp_path / "samples-rgb.mp4", [0], fps=2, macro_block_size=1, ffmpeg_log_level="error")
        eval_module.iio.imwrite(str(tmp_path / "samples-rgb" / "000.png"), [0])
        eval_module.iio.imwrite(str(tmp_path / "CLIP.MP4"), [0], fps=5)
        assert eval_module.iio.imread("x.png") == "x.png"  # everything else passes through
    assert calls == [(str(tmp_path / "samples-rgb" / "000.png"), {})]
    assert proxy.skipped == [str(tmp_path / "samples-rgb.mp4"), str(tmp_path / "CLIP.MP4")]
    assert eval_module.iio is iio
    with pytest.raises(ZeroDivisionError), seva_adapter.without_mp4_writes(eval_module):
        1 / 0
    assert eval_module.iio is iio
