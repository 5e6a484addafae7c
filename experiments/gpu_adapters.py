"""GPU proof of the real-model adapters, end to end, with RANDOMLY INITIALISED weights.

    python experiments/gpu_adapters.py --out OUT --upstream UPSTREAM [--extra-site DIR]

UPSTREAM holds source checkouts: stable-virtual-camera/ (package seva), dust3r/ (with its
croco/ submodule), vggt/, Depth-Anything-V2/. Needs a CUDA GPU, torch, and the upstream
packages' pip dependencies (``--extra-site`` is appended to sys.path for wheels installed with
``pip install --target``) — except gradio, which ``seva/sampling.py`` imports only for its GUI's
progress-bar annotations: the Seva adapter stands in for it (docs/ADAPTERS.md). A small Seva
config: ``--only seva --seva-steps 4``. What Seva needs on a machine without network (the
``.seva_carry/`` folder: upstream source and wheels) and the exact device command are in
docs/ADAPTERS.md, "Carrying Seva to the GPU machine".

CPU smoke test of the Seva stage (no GPU): ``--only seva --device cpu --tiny`` — the same
adapter calls and upstream code at REDUCED WIDTH (SEVA_TINY, VAE_TINY, CLIP_TINY, 64x64), with
upstream's hard-coded "cuda" redirected to the CPU (``cuda_on_cpu``); labelled so in the JSON.

For each model the script builds the upstream network with random weights, writes it in
the file layout of the released checkpoint (Seva: modelv1.1.safetensors + a diffusers VAE
folder + an open_clip ViT-H-14 file; DUSt3R: a .pth with its pickled args; VGGT: model.pt;
Depth Anything V2: depth_anything_v2_vitl.pth and a metric vits one), builds the adapter
from those paths, and runs it: Seva on a 21-camera orbit, DUSt3R and VGGT on 10 frames of
Seva's video and on one frame, Depth Anything on the input frame. It records load and run
time, peak GPU memory, output shapes and dtypes, and checks that the adapters' cameras
reproject their own points onto the pixel centres (the +0.5 px convention on real
upstream output) and that VGGT's points equal upstream's unproject_depth_map_to_point_map.

Random weights: the frames, points and cameras are meaningless; what is proven is that the
calls run, with the shapes, dtypes, memory and time of the real architectures. One change
to the random VGGT: the camera head's last layer has its two field-of-view rows scaled by 0.1
and their biases raised by 0.3 (summed over 4 refinement iterations, FOV ~1.2 rad), because an
untrained head's FOV passes a ReLU and is often exactly 0 (infinite focal length), which the
adapter rightly rejects.

Writes OUT/gpu_adapters.json (after every stage) and prints a table.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import math
import os
import sys
import tempfile
import time
import traceback
from pathlib import Path
from unittest import mock

ROOT = Path(__file__).resolve().parent.parent

# The SD 2.1 VAE's architecture (stabilityai/stable-diffusion-2-1-base, vae/config.json).
VAE_SD21 = {
    "in_channels": 3,
    "out_channels": 3,
    "down_block_types": ["DownEncoderBlock2D"] * 4,
    "up_block_types": ["UpDecoderBlock2D"] * 4,
    "block_out_channels": [128, 256, 512, 512],
    "layers_per_block": 2,
    "act_fn": "silu",
    "latent_channels": 4,
    "norm_num_groups": 32,
    "sample_size": 768,
    "scaling_factor": 0.18215,
}
# --tiny (a CPU smoke test, NOT the released architecture): the same module types at reduced
# width, so that the whole call chain runs on a 2-core CPU in about a minute. Seva's CLIP
# embedding width is its cross-attention width (context_dim), so CLIP_TINY's embed_dim matches it;
# the VAE keeps its 4 levels (8x down-sampling) and 4 latent channels, which Seva's shapes need.
SEVA_TINY = {"model_channels": 32, "channel_mult": [1, 2, 2, 2], "num_head_channels": 16, "context_dim": 64}
VAE_TINY = {**VAE_SD21, "block_out_channels": [16, 16, 16, 16], "layers_per_block": 1, "norm_num_groups": 8}
CLIP_TINY = {
    "embed_dim": 64,
    "vision_cfg": {"image_size": 224, "layers": 2, "width": 64, "head_width": 32, "patch_size": 32},
    "text_cfg": {"context_length": 77, "vocab_size": 49408, "width": 64, "heads": 2, "layers": 1},
}
SEVA_TINY_IMAGE = (64, 64)
CUDA_ON_CPU_NOTE = (
    "CPU SMOKE TEST: seva/eval.py hard-codes 'cuda' (.to('cuda'), load_model(device='cuda'), torch.autocast('cuda')); "
    "a TorchFunctionMode rewrote every CUDA device argument to the CPU, torch.cuda.is_available() answered True while "
    "the adapter loaded, and the bf16 Seva network was cast to float32 (autocast('cuda') is off without CUDA). "
    "Upstream code not edited."
)


def cpu_name() -> str:
    """The processor's model name (``_common.cpu_model``), else platform.machine()."""
    import platform

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _common import cpu_model

    return cpu_model() or platform.machine()


@contextlib.contextmanager
def seva_tiny_architectures(work: Path):
    """--tiny: while active, ``seva.utils.load_model`` (which builds ``Seva(SevaParams())``)
    builds ``SevaParams(**SEVA_TINY)``, and open_clip's ``"ViT-H-14"`` (the name
    ``seva.modules.conditioner.CLIPConditioner`` asks for) is ``CLIP_TINY``, registered
    through ``open_clip.add_model_config`` from ``work/open_clip_tiny/ViT-H-14.json``. Both are
    put back afterwards. Upstream code is not edited."""
    import open_clip
    import seva.model
    import seva.utils
    from open_clip import factory

    folder = work / "open_clip_tiny"
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "ViT-H-14.json").write_text(json.dumps(CLIP_TINY))
    saved_clip = open_clip.get_model_config("ViT-H-14")
    saved_params = seva.utils.SevaParams
    open_clip.add_model_config(folder)
    seva.utils.SevaParams = functools.partial(seva.model.SevaParams, **SEVA_TINY)
    try:
        yield
    finally:
        seva.utils.SevaParams = saved_params
        factory._MODEL_CONFIG_PATHS.remove(folder)
        factory._MODEL_CONFIGS["ViT-H-14"] = saved_clip


@contextlib.contextmanager
def cuda_on_cpu(torch):
    """--device cpu (smoke test): Seva's sampling hard-codes the device "cuda"; while active,
    every device argument naming CUDA that reaches a torch function or tensor method
    (``.to("cuda")``, ``device=...``, ``Module.to`` through ``Tensor.to``) is rewritten to
    the CPU by a ``TorchFunctionMode``. ``torch.autocast("cuda")`` is not a torch function:
    without CUDA torch turns it off (with a warning). Upstream code is not edited."""
    from torch.overrides import TorchFunctionMode

    def to_cpu(x):
        if isinstance(x, str) and x.startswith("cuda"):
            return "cpu"
        if isinstance(x, torch.device) and x.type == "cuda":
            return torch.device("cpu")
        return x

    class CudaToCpu(TorchFunctionMode):
        def __torch_function__(self, func, types, args=(), kwargs=None):
            return func(*map(to_cpu, args), **{k: to_cpu(v) for k, v in (kwargs or {}).items()})

    with CudaToCpu():
        yield


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--upstream", type=Path, required=True)
    parser.add_argument("--extra-site", type=Path, default=None)
    parser.add_argument(
        "--work",
        type=Path,
        default=Path(tempfile.gettempdir()) / "vger-random-weights",
        help="where the random checkpoints are written (~16 GB)",
    )
    parser.add_argument("--seva-frames", type=int, default=21)
    parser.add_argument("--seva-steps", type=int, default=50)
    parser.add_argument("--fusion-frames", type=int, default=10)
    parser.add_argument("--dust3r-niter", type=int, default=300)
    parser.add_argument(
        "--only",
        default="seva,dust3r,vggt,depth-anything",
        help="stages, run in this order; the reconstructors take Seva's video when Seva ran first",
    )
    parser.add_argument("--deadline-s", type=float, default=None, help="start no stage after this many seconds")
    parser.add_argument(
        "--device",
        default="cuda",
        choices=("cuda", "cpu"),
        help="cpu: a smoke test of the Seva stage only (with --tiny), upstream's hard-coded 'cuda' redirected",
    )
    parser.add_argument(
        "--tiny",
        action="store_true",
        help="Seva at REDUCED WIDTH, 64x64 (a CPU smoke test; not the released architecture)",
    )
    args = parser.parse_args(argv)
    cuda = args.device == "cuda"
    if not cuda and (not args.tiny or set(args.only.split(",")) - {"seva", ""}):
        raise SystemExit("--device cpu runs only --only seva --tiny (a smoke test)")
    if args.extra_site is not None:
        sys.path.append(str(args.extra_site))  # after the machine's own packages
    sys.path.insert(0, str(ROOT))
    for name in ("stable-virtual-camera", "dust3r", "vggt"):  # Depth-Anything-V2: the adapter's repo=
        sys.path.insert(0, str(args.upstream / name))

    import numpy as np
    import torch

    import vger_jax.host.adapters as adapters
    from vger_jax.host import Video, camera_path, filter_by_confidence, look_at_camera, subsample_frames
    from vger_jax.storage import atomic_write_json

    args.out.mkdir(parents=True, exist_ok=True)
    args.work.mkdir(parents=True, exist_ok=True)
    report = {
        "what": "adapters end to end with RANDOMLY INITIALISED weights (outputs meaningless; calls, shapes, memory, time proven)",
        "device": torch.cuda.get_device_name(0) if cuda else f"cpu (smoke test), {os.cpu_count()} cores, {cpu_name()}",
        "torch": torch.__version__,
        "cuda": torch.version.cuda,
        "stages": {},
    }

    def save():
        atomic_write_json(args.out / "gpu_adapters.json", report)

    t_start = time.perf_counter()

    def sync():
        if cuda:
            torch.cuda.synchronize()

    def reset_peak():
        if cuda:
            torch.cuda.empty_cache()
            torch.cuda.reset_peak_memory_stats()

    def peak_gib():
        return round(torch.cuda.max_memory_allocated() / 2**30, 2) if cuda else None

    def stage(name, fn):
        if args.deadline_s is not None and time.perf_counter() - t_start > args.deadline_s:
            report["stages"][name] = {"ok": False, "error": f"not started: past the {args.deadline_s:g} s deadline"}
            save()
            return report["stages"][name]
        sync()
        reset_peak()
        t0 = time.perf_counter()
        try:
            result = fn()
            result["ok"] = True
        except Exception as err:  # recorded, and the next stage still runs
            result = {"ok": False, "error": f"{type(err).__name__}: {err}", "traceback": traceback.format_exc()[-3000:]}
        sync()
        result["stage_s"] = round(time.perf_counter() - t0, 2)
        result["peak_gpu_gib"] = peak_gib()
        report["stages"][name] = result
        save()
        print(f"[{name}] {'ok' if result['ok'] else 'FAILED: ' + result['error']} ({result['stage_s']} s)", flush=True)
        return result

    def attempt(fn):
        """fn() or the error it raised, so one failing call does not hide the others."""
        try:
            return fn()
        except Exception as err:
            return {"error": f"{type(err).__name__}: {err}", "traceback": traceback.format_exc()[-2000:]}

    def timed(fn):
        sync()
        t0 = time.perf_counter()
        out = fn()
        sync()
        return out, round(time.perf_counter() - t0, 3)

    def reprojection_error(recon, n_views=None):
        """Max |projection of each point - its pixel centre| over the views (pixels); the
        points of a depth-unprojecting model must land on (u + 0.5, v + 0.5)."""
        cams = recon.cameras
        worst = 0.0
        for i in range(len(cams) if n_views is None else n_views):
            sel = recon.frame_index == i
            uv, z = cams.project(recon.points[sel].astype(np.float64), i)
            ok = z > 1e-6
            frac = uv[ok] - np.floor(uv[ok])
            worst = max(worst, float(np.abs(frac - 0.5).max()) if ok.any() else 0.0)
        return worst

    def run_one(rec, video):
        torch.cuda.reset_peak_memory_stats()
        recon, run_s = timed(lambda: rec.reconstruct(video))
        return {
            "frames": len(video),
            "reconstruct_s": run_s,
            "peak_gpu_gib": round(torch.cuda.max_memory_allocated() / 2**30, 2),
            "reprojection_px": reprojection_error(recon),
            **describe(recon),
        }

    def describe(recon):
        conf = recon.confidence
        info = {
            "points": len(recon),
            "points_dtype": str(recon.points.dtype),
            "confidence_kind": recon.confidence_kind,
            "confidence_range": [float(conf.min()), float(np.median(conf)), float(conf.max())],
            "cameras": None
            if recon.cameras is None
            else [len(recon.cameras), recon.cameras.width, recon.cameras.height],
            "source": recon.source,
        }
        try:
            info["default_filter_keeps"] = len(filter_by_confidence(recon))
        except ValueError as err:
            info["default_filter_error"] = str(err)
            info["percentile_50_keeps"] = len(filter_by_confidence(recon, percentile=50.0))
        return info

    # ---------------------------------------------------------------- input
    H0, W0 = 480, 640
    yy, xx = np.mgrid[:H0, :W0]
    image = np.stack([xx * 255 // W0, yy * 255 // H0, ((xx // 40 + yy // 40) % 2) * 255], -1).astype(np.uint8)
    image[(xx - 320) ** 2 + (yy - 240) ** 2 < 90**2] = (220, 40, 40)
    input_cam = look_at_camera([0.0, -2.0, 0.6], [0.0, 0.0, 0.2], W0, H0)
    trajectory = camera_path("orbit", args.seva_frames, input_cam, [0.0, 0.0, 0.2], orbit_degrees=60.0)
    state = {"video": None}

    # ---------------------------------------------------------------- Seva
    def run_seva():
        import open_clip
        import safetensors.torch
        from diffusers.models import AutoencoderKL
        from seva.model import Seva, SevaParams

        from vger_jax.host.adapters.seva import cover_resize_and_crop

        d = args.work / ("seva_tiny" if args.tiny else "seva")
        (d / "vae").mkdir(parents=True, exist_ok=True)
        shapes = seva_tiny_architectures(d) if args.tiny else contextlib.nullcontext()
        on_cpu = contextlib.nullcontext() if cuda else cuda_on_cpu(torch)
        with shapes, on_cpu:
            t0 = time.perf_counter()
            with torch.device(args.device):
                model = Seva(SevaParams(**(SEVA_TINY if args.tiny else {}))).to(torch.bfloat16)
            safetensors.torch.save_file(
                {k: v.contiguous() for k, v in model.state_dict().items()}, str(d / "modelv1.1.safetensors")
            )
            n_params = sum(p.numel() for p in model.parameters())
            del model
            AutoencoderKL(**(VAE_TINY if args.tiny else VAE_SD21)).save_pretrained(str(d / "vae"))
            with torch.device(args.device):
                clip = open_clip.create_model("ViT-H-14", pretrained=None)
            torch.save(clip.state_dict(), str(d / "open_clip_pytorch_model.bin"))
            del clip
            reset_peak()
            build_s = round(time.perf_counter() - t0, 2)
            gen = adapters.make_video_generator(
                "seva",
                weights=str(d / "modelv1.1.safetensors"),
                vae=str(d / "vae"),
                clip=str(d / "open_clip_pytorch_model.bin"),
                device="cuda",
                num_steps=args.seva_steps,
                image_size=SEVA_TINY_IMAGE if args.tiny else (576, 576),
            )
            if cuda:
                _, load_s = timed(gen.load)
            else:  # the adapter refuses a machine without CUDA; the smoke test says it has one while it loads
                with mock.patch.object(torch.cuda, "is_available", lambda: True):
                    loaded, load_s = timed(gen.load)
                loaded.model.float()  # bf16 as released; CPU matmuls get no autocast("cuda") to cast them
            reset_peak()
            cpu0 = time.process_time()
            video, run_s = timed(lambda: gen.generate(image, trajectory, seed=0))
            generate_cpu_s = round(time.process_time() - cpu0, 2)
            generate_peak = peak_gib()
            preset = gen.preset_trajectory("orbit", 5)
        prepared, _ = cover_resize_and_crop(image, trajectory.K[0], *gen.image_size)
        state["video"] = video
        return {
            "architecture": (
                f"TINY, REDUCED WIDTH (smoke test, not the released model): Seva {SEVA_TINY}, VAE {VAE_TINY}, "
                f"open_clip ViT-H-14 replaced by {CLIP_TINY}, {SEVA_TINY_IMAGE[0]}x{SEVA_TINY_IMAGE[1]} px"
                if args.tiny
                else "released: SevaParams() defaults (Seva 1.1), SD 2.1 VAE, open_clip ViT-H-14, 576x576 px"
            ),
            "cpu_shim": None if cuda else CUDA_ON_CPU_NOTE,
            "seva_params": n_params,
            "random_checkpoints_s": build_s,
            "load_s": load_s,
            "generate_s": run_s,
            "generate_process_cpu_s": generate_cpu_s,
            "num_steps": args.seva_steps,
            "frames": list(video.frames.shape),
            "frames_dtype": str(video.frames.dtype),
            "cameras": [len(video.cameras), video.cameras.width, video.cameras.height],
            "K0": np.round(video.cameras.K[0], 3).tolist(),
            "frame0_is_the_prepared_input": bool(np.array_equal(video.frames[0], prepared)),
            "frame_std": float(video.frames[1:].std()),
            "source": video.source,
            "preset_orbit_5_centres": np.round(preset.centers, 3).tolist(),
            "generate_peak_gpu_gib": generate_peak,
        }

    order = [name for name in args.only.split(",") if name]
    if order and order[0] == "seva":
        stage("seva", run_seva)
    if state["video"] is None:  # Seva skipped or failed: shifted crops of the input stand in
        frames = np.stack([np.roll(image[:, :480], 8 * i, axis=1)[:, :480] for i in range(args.seva_frames)])
        state["video"] = Video(frames=frames, cameras=None, synthetic=True, source="shifted crops (stand-in)")
    fusion_video = subsample_frames(state["video"], min(args.fusion_frames, len(state["video"])))
    single = subsample_frames(state["video"], 1)

    # ---------------------------------------------------------------- DUSt3R
    def run_dust3r():
        import argparse as _argparse

        from dust3r.model import AsymmetricCroCo3DStereo

        d = args.work / "dust3r"
        d.mkdir(parents=True, exist_ok=True)
        # The released DUSt3R_ViTLarge_BaseDecoder_512_dpt architecture (README checkpoint table).
        spec = (
            "AsymmetricCroCo3DStereo(pos_embed='RoPE100', patch_embed_cls='ManyAR_PatchEmbed', img_size=(512, 512), "
            "head_type='dpt', output_mode='pts3d', depth_mode=('exp', -inf, inf), conf_mode=('exp', 1, inf), "
            "enc_embed_dim=1024, enc_depth=24, enc_num_heads=16, dec_embed_dim=768, dec_depth=12, dec_num_heads=12)"
        )
        t0 = time.perf_counter()
        with torch.device("cuda"):
            net = AsymmetricCroCo3DStereo(
                pos_embed="RoPE100",
                patch_embed_cls="ManyAR_PatchEmbed",
                img_size=(512, 512),
                head_type="dpt",
                output_mode="pts3d",
                depth_mode=("exp", -math.inf, math.inf),
                conf_mode=("exp", 1, math.inf),
                enc_embed_dim=1024,
                enc_depth=24,
                enc_num_heads=16,
                dec_embed_dim=768,
                dec_depth=12,
                dec_num_heads=12,
            )
        path = d / "DUSt3R_ViTLarge_BaseDecoder_512_dpt.pth"
        torch.save({"args": _argparse.Namespace(model=spec), "model": net.state_dict()}, str(path))
        n_params = sum(p.numel() for p in net.parameters())
        del net
        build_s = round(time.perf_counter() - t0, 2)
        rec = adapters.make_reconstructor("dust3r", weights=str(path), device="cuda", niter=args.dust3r_niter)
        _, load_s = timed(rec.load)
        return {
            "dust3r_params": n_params,
            "random_checkpoint_s": build_s,
            "load_s": load_s,
            "multi_view": attempt(lambda: run_one(rec, fusion_video)),
            "single_image": attempt(lambda: run_one(rec, single)),
        }

    # ---------------------------------------------------------------- VGGT
    def run_vggt():
        from vggt.models.vggt import VGGT
        from vggt.utils.geometry import unproject_depth_map_to_point_map
        from vggt.utils.load_fn import load_and_preprocess_images
        from vggt.utils.pose_enc import pose_encoding_to_extri_intri

        from vger_jax.host.adapters._common import float_images_to_uint8, write_png_frames
        from vger_jax.host.adapters.vggt import vggt_to_reconstruction

        d = args.work / "vggt"
        d.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        with torch.device("cuda"):
            net = VGGT()
        with torch.no_grad():  # see the module docstring
            net.camera_head.pose_branch.fc2.weight[7:9] *= 0.1
            net.camera_head.pose_branch.fc2.bias[7:9] += 0.3
        torch.save(net.state_dict(), str(d / "model.pt"))
        n_params = sum(p.numel() for p in net.parameters())
        del net
        torch.cuda.empty_cache()
        build_s = round(time.perf_counter() - t0, 2)
        rec = adapters.make_reconstructor("vggt", weights=str(d / "model.pt"), device="cuda")
        loaded, load_s = timed(rec.load)
        multi = attempt(lambda: run_one(rec, fusion_video))
        one = attempt(lambda: run_one(rec, single))
        # Upstream's own unprojection and the adapter's conversion of the same outputs.
        paths = write_png_frames(np.asarray(fusion_video.frames), d / "frames")
        images = load_and_preprocess_images(paths).to("cuda")
        with torch.no_grad(), torch.autocast("cuda", dtype=loaded.dtype):
            preds = loaded.model(images)
        extr, intr = pose_encoding_to_extri_intri(preds["pose_enc"], images.shape[-2:])
        host = {
            k: v.float().cpu().numpy().squeeze(0)
            for k, v in {"extr": extr, "intr": intr, "depth": preds["depth"], "conf": preds["depth_conf"]}.items()
        }
        upstream = unproject_depth_map_to_point_map(host["depth"], host["extr"], host["intr"])
        ours = vggt_to_reconstruction(
            host["extr"],
            host["intr"],
            host["depth"],
            host["conf"],
            float_images_to_uint8(images.float().cpu().numpy(), (0.0, 1.0)),
            source="check",
        )
        keep = host["depth"][..., 0] > 1e-8
        diff = float(np.abs(upstream[keep].astype(np.float64) - ours.points.astype(np.float64)).max())
        scale = float(np.abs(upstream[keep]).max())
        return {
            "vggt_params": n_params,
            "random_checkpoint_s": build_s,
            "load_s": load_s,
            "autocast_dtype": str(loaded.dtype),
            "multi_view": multi,
            "single_image": one,
            "max_abs_diff_vs_upstream_unproject": diff,
            "upstream_points_max_abs": scale,
        }

    # ---------------------------------------------------------------- Depth Anything V2
    def run_depth_anything():
        repo = args.upstream / "Depth-Anything-V2"
        sys.path.insert(0, str(repo))
        from depth_anything_v2.dpt import DepthAnythingV2 as Relative

        from vger_jax.host.adapters.depth_anything import DEPTH_ANYTHING_CONFIGS

        d = args.work / "depth_anything"
        d.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        with torch.device("cuda"):
            torch.save(Relative(**DEPTH_ANYTHING_CONFIGS["vitl"]).state_dict(), str(d / "depth_anything_v2_vitl.pth"))
        sys.path.remove(str(repo))
        for name in [n for n in sys.modules if n.startswith("depth_anything_v2")]:
            del sys.modules[name]
        sys.path.insert(0, str(repo / "metric_depth"))
        from depth_anything_v2.dpt import DepthAnythingV2 as Metric

        torch.save(
            Metric(**DEPTH_ANYTHING_CONFIGS["vits"], max_depth=20.0).state_dict(),
            str(d / "depth_anything_v2_metric_hypersim_vits.pth"),
        )
        sys.path.remove(str(repo / "metric_depth"))
        build_s = round(time.perf_counter() - t0, 2)
        out = {"random_checkpoints_s": build_s}
        for label, file in (
            ("relative_vitl", "depth_anything_v2_vitl.pth"),
            ("metric_hypersim_vits", "depth_anything_v2_metric_hypersim_vits.pth"),
        ):
            rec = adapters.make_reconstructor("depth-anything", weights=str(d / file), device="cuda", repo=str(repo))
            _, load_s = timed(rec.load)
            out[label] = {"load_s": load_s, **attempt(lambda r=rec: run_one(r, single))}
        return out

    runners = {"seva": run_seva, "dust3r": run_dust3r, "vggt": run_vggt, "depth-anything": run_depth_anything}
    for name in order:
        if name not in runners:
            raise SystemExit(f"unknown stage {name!r}; stages: {', '.join(runners)}")
        if name == "seva" and order[0] == "seva":
            continue
        stage(name, runners[name])

    # ---------------------------------------------------------------- table
    print(f"\n{report['device']}, torch {report['torch']} — random weights")
    print(f"{'stage':<34}{'ok':<5}{'load s':>9}{'run s':>9}{'peak GiB':>10}  output")
    for name, r in report["stages"].items():
        if not r["ok"]:
            print(f"{name:<34}{'NO':<5}  {r['error'][:90]}")
            continue
        rows = (
            [(name, r)]
            if name == "seva"
            else [
                (f"{name}/{k}", {**r, **v})
                for k, v in r.items()
                if isinstance(v, dict) and ("points" in v or "error" in v)
            ]
        )
        for label, v in rows:
            if "error" in v:
                print(f"{label:<34}{'NO':<5}  {v['error'][:90]}")
                continue
            run = v.get("generate_s", v.get("reconstruct_s"))
            peak = v.get("generate_peak_gpu_gib", v.get("peak_gpu_gib"))
            peak = float("nan") if peak is None else peak  # None: no GPU (the CPU smoke test)
            what = (
                f"frames {v['frames']}"
                if name == "seva"
                else f"{v['points']} pts, reproj {v['reprojection_px']:.1e} px"
            )
            print(f"{label:<34}{'yes':<5}{v.get('load_s', float('nan')):>9.2f}{run:>9.2f}{peak:>10.2f}  {what}")
    return report


if __name__ == "__main__":
    main()


# ------------------------------------------------- Depth Anything V2 through transformers
# Called on its own, not by main():
#   python -c "import sys; sys.path.insert(0, 'experiments'); import gpu_adapters as g; g.run_depth_anything_transformers('OUT')"
HUB_ARCHITECTURES = {
    # Tiny: 0.21 M parameters (its DPT neck and head), seconds on a CPU (the CI-free test runs this one).
    "tiny": {
        "backbone": {
            "hidden_size": 32,
            "num_hidden_layers": 4,
            "num_attention_heads": 2,
            "intermediate_size": 64,
            "out_indices": [1, 2, 3, 4],
        },
        "reassemble_hidden_size": 32,
        "neck_hidden_sizes": [8, 16, 32, 64],
        "fusion_hidden_size": 16,
        "head_hidden_size": 8,
    },
    # The architecture of depth-anything/Depth-Anything-V2-Small-hf (ViT-S/14 DINOv2, 24.8 M parameters).
    "small": {
        "backbone": {
            "hidden_size": 384,
            "num_hidden_layers": 12,
            "num_attention_heads": 6,
            "intermediate_size": 1536,
            "out_indices": [3, 6, 9, 12],
        },
        "reassemble_hidden_size": 384,
        "neck_hidden_sizes": [48, 96, 192, 384],
        "fusion_hidden_size": 64,
        "head_hidden_size": 32,
    },
}


def reprojection_px(recon) -> float:
    """Max |projection of each point - its pixel centre| over the views of a Reconstruction
    (pixels): the points of a depth-unprojecting model must land on (u + 0.5, v + 0.5)."""
    import numpy as np

    worst = 0.0
    for i in range(len(recon.cameras)):
        uv, z = recon.cameras.project(recon.points[recon.frame_index == i].astype(np.float64), i)
        ok = z > 1e-6
        frac = uv[ok] - np.floor(uv[ok])
        worst = max(worst, float(np.abs(frac - 0.5).max()) if ok.any() else 0.0)
    return worst


def run_depth_anything_transformers(out_dir, sizes=("tiny", "small"), device=None, image_size=(60, 80)) -> dict:
    """The transformers path of DepthAnythingV2Reconstructor with RANDOMLY INITIALISED weights:
    for each architecture in ``sizes`` and each kind (relative; metric, max_depth 20), builds
    ``DepthAnythingForDepthEstimation`` from a DepthAnythingConfig, saves it in hub format
    (``save_pretrained``: config.json + model.safetensors, plus the DA-V2 preprocessor_config.json)
    to a temporary folder, loads it back through the adapter (local files only) and runs
    ``predict`` and ``reconstruct`` on a small image. Checks the adapter's numpy pre- and
    post-processing against transformers' own (its DPT image processor, the model, and
    ``post_process_depth_estimation``): max |pixel_values| difference and max relative
    difference of the predicted map. The head's last layer is rescaled to unit output spread
    on the test image (bias 1 for relative, 0 for metric) so an untrained map is not constant. Writes OUT/depth_anything_transformers.json.
    device: None picks cuda when available, else cpu.
    """
    import json
    import os

    sys.path.insert(0, str(ROOT))
    import numpy as np
    import torch
    import transformers

    from vger_jax.host import Video
    from vger_jax.host.adapters import DepthAnythingV2Reconstructor
    from vger_jax.host.adapters.depth_anything import HUB_PREPROCESSING, hub_preprocess
    from vger_jax.storage import atomic_write_json

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    device = device or ("cuda" if torch.cuda.is_available() else "cpu")
    cuda = device.startswith("cuda")
    report = {
        "what": "Depth Anything V2 through transformers with RANDOMLY INITIALISED weights (outputs meaningless; "
        "loading, shapes, pre/post-processing vs transformers' own, time proven)",
        "device": torch.cuda.get_device_name(0) if cuda else "cpu",
        "torch": torch.__version__,
        "transformers": transformers.__version__,
        "runs": {},
    }
    processor_cls = getattr(transformers, "DPTImageProcessorPil", None) or transformers.DPTImageProcessor
    processor = processor_cls(
        size={"height": HUB_PREPROCESSING["size"][0], "width": HUB_PREPROCESSING["size"][1]},
        keep_aspect_ratio=True,
        ensure_multiple_of=14,
        resample=3,
        do_rescale=True,
        rescale_factor=1 / 255,
        do_normalize=True,
        image_mean=list(HUB_PREPROCESSING["image_mean"]),
        image_std=list(HUB_PREPROCESSING["image_std"]),
        do_pad=False,
    )
    report["reference_processor"] = processor_cls.__name__
    rng = np.random.default_rng(0)
    h, w = image_size
    yy, xx = np.mgrid[0:h, 0:w]
    image = np.stack([255 * xx / (w - 1), 255 * yy / (h - 1), rng.uniform(0, 255, (h, w))], -1).astype(np.uint8)

    def sync():
        if cuda:
            torch.cuda.synchronize()

    def peak_gib():
        return round(torch.cuda.max_memory_allocated() / 2**30, 4) if cuda else None

    with tempfile.TemporaryDirectory() as tmp:
        for size in sizes:
            arch = HUB_ARCHITECTURES[size]
            for kind in ("relative", "metric"):
                label = f"{size}_{kind}"
                try:
                    torch.manual_seed(0)
                    backbone = transformers.Dinov2Config(
                        image_size=518, patch_size=14, reshape_hidden_states=False, **arch["backbone"]
                    )
                    config = transformers.DepthAnythingConfig(
                        backbone_config=backbone,
                        reassemble_hidden_size=arch["reassemble_hidden_size"],
                        neck_hidden_sizes=arch["neck_hidden_sizes"],
                        fusion_hidden_size=arch["fusion_hidden_size"],
                        head_hidden_size=arch["head_hidden_size"],
                        depth_estimation_type=kind,
                        max_depth=20 if kind == "metric" else 1,
                    )
                    model = transformers.DepthAnythingForDepthEstimation(config).eval()
                    # An untrained head's last layer varies by ~1e-5 over the image: rescale it so its
                    # output has unit spread (bias 1 for the relative ReLU, 0 for the metric sigmoid).
                    seen = []
                    hook = model.head.conv3.register_forward_hook(lambda m, i, o: seen.append(o.detach()))
                    with torch.no_grad():
                        model(pixel_values=torch.from_numpy(hub_preprocess(image)))
                        hook.remove()
                        spread = float(seen[0].std()) or 1.0
                        model.head.conv3.weight.div_(spread)
                        model.head.conv3.bias.fill_(1.0 if kind == "relative" else 0.0)
                    folder = Path(tmp) / label
                    model.save_pretrained(folder)
                    (folder / "preprocessor_config.json").write_text(
                        json.dumps(
                            {
                                "image_processor_type": "DPTImageProcessor",
                                "do_resize": True,
                                "do_rescale": True,
                                "do_normalize": True,
                                "do_pad": False,
                                "keep_aspect_ratio": True,
                                "ensure_multiple_of": 14,
                                "resample": 3,
                                "rescale_factor": 1 / 255,
                                "size": {"height": HUB_PREPROCESSING["size"][0], "width": HUB_PREPROCESSING["size"][1]},
                                "image_mean": list(HUB_PREPROCESSING["image_mean"]),
                                "image_std": list(HUB_PREPROCESSING["image_std"]),
                            }
                        )
                    )
                    files = sorted(os.listdir(folder))
                    rec = DepthAnythingV2Reconstructor(folder, device=device)
                    sync()
                    if cuda:
                        torch.cuda.empty_cache()
                        torch.cuda.reset_peak_memory_stats()
                    t0 = time.perf_counter()
                    rec.load()
                    sync()
                    load_s = time.perf_counter() - t0
                    t0 = time.perf_counter()
                    prediction = rec.predict(image)
                    sync()
                    predict_s = time.perf_counter() - t0
                    t0 = time.perf_counter()
                    recon = rec.reconstruct(
                        Video(frames=image[None], cameras=None, synthetic=True, source="test image")
                    )
                    sync()
                    reconstruct_s = time.perf_counter() - t0
                    peak = peak_gib()
                    # transformers' own pipeline on the same model.
                    inputs = processor(images=image, return_tensors="pt")
                    ref_pixels = inputs["pixel_values"].numpy()
                    ours_pixels = hub_preprocess(image, rec.preprocessing)
                    with torch.no_grad():
                        outputs = rec.load().model(pixel_values=inputs["pixel_values"].to(device))
                    reference = processor.post_process_depth_estimation(outputs, target_sizes=[(h, w)])[0][
                        "predicted_depth"
                    ]
                    reference = reference.float().cpu().numpy()
                    scale = float(np.abs(reference).max())
                    report["runs"][label] = {
                        "ok": True,
                        "files": files,
                        "backend": rec.backend,
                        "kind": rec.kind,
                        "max_depth": rec.max_depth,
                        "parameters": int(sum(p.numel() for p in model.parameters())),
                        "input_shape": list(ours_pixels.shape),
                        "reference_input_shape": list(ref_pixels.shape),
                        "pixel_values_max_abs_diff": (
                            float(np.abs(ref_pixels - ours_pixels).max())
                            if ref_pixels.shape == ours_pixels.shape
                            else None
                        ),
                        "prediction_shape": list(prediction.shape),
                        "prediction_dtype": str(prediction.dtype),
                        "points_dtype": str(recon.points.dtype),
                        "model_dtype": str(next(rec.load().model.parameters()).dtype),
                        "reprojection_px": reprojection_px(recon),
                        "prediction_range": [float(prediction.min()), float(prediction.max())],
                        "prediction_max_rel_diff_vs_transformers": float(
                            np.abs(prediction - reference).max() / max(scale, 1e-12)
                        ),
                        "points": int(len(recon.points)),
                        "source": recon.source,
                        "load_s": round(load_s, 3),
                        "predict_s": round(predict_s, 3),
                        "reconstruct_s": round(reconstruct_s, 3),
                        "peak_gpu_gib": peak,
                    }
                except Exception as err:  # recorded; the next run still goes
                    import traceback

                    report["runs"][label] = {
                        "ok": False,
                        "error": f"{type(err).__name__}: {err}",
                        "traceback": traceback.format_exc()[-2000:],
                    }
                atomic_write_json(out_dir / "depth_anything_transformers.json", report)
                r = report["runs"][label]
                print(
                    f"[depth-anything-transformers {label}] {'ok' if r['ok'] else 'FAILED: ' + r['error']}", flush=True
                )
    return report
