"""The clouds of the paper-recipe experiments, made on the CPU (open3d renders them) and saved
as small NPZ files for the GPU run (``experiments/gpu_paper.py``), which has no open3d.

    python experiments/make_paper_clouds.py --out experiments/data/paper_clouds            # 6 scenes x 3 seeds
    python experiments/make_paper_clouds.py --out /tmp/clouds --quick --scenes table --seeds 0   # tests

For each scene and seed (``BenchmarkSettings(seed=s)``: the ground-truth sample and the |P|
subsample change with the seed; the renders do not) every structure's cloud is prepared
exactly as ``vger_jax.udf.fit_udf`` prepares it (``prepare_cloud``: finite points,
normalisation to [-1, 1] by the cloud's own box, uniform subsample to |P| with the seed), and
what the UDF fit needs is stored: the |P| normalised points (float32) and the cloud's
Similarity, plus the ground truth's Similarity (the frame of every rollout). A fit of those
points on the GPU is the fit ``fit_udf`` would do of the full cloud.

Structures (``PAPER_STRUCTURES``; all SYNTHETIC):

* ``ground_truth``: the ground-truth points themselves (the paper's "DUSt3R on all photos");
* ``fusion``: multi-view fusion of K = 10 rendered frames (the VGER path, oracle video);
* ``single_smeared``: the monocular baseline (smeared exact depth; stands in for DepthAnything-V2);
* ``vggt_1view`` and ``dust3r_1view`` (with ``--baselines``): the single-view VGGT and DUSt3R
  rows of the paper's Table 1, as *synthetic stand-ins* of our choosing (``STAND_INS``): the
  same single-view depth error model with other boundary smearing, a global depth-scale error
  and depth noise. Their parameters are not calibrated to those models; they only make the
  rows exist with a plausible kind of error.

Writes ``<scene>.npz`` per scene (keys ``s<seed>/<structure>/points|center|scale``,
``s<seed>/gt_center|gt_scale``, ``meta`` (JSON)) and ``manifest.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import vger_jax  # noqa: E402,F401  (sets XLA flags before jax starts)

# isort: split

import numpy as np  # noqa: E402

from _common import SYNTHETIC_BANNER, Stopwatch, git_commit  # noqa: E402

PAPER_STRUCTURES = {
    "ground_truth": "ground-truth points (stands in for the paper's DUSt3R on all 10 photos)",
    "fusion": "multi-view fusion, K = 10 rendered frames (VGER path, oracle video)",
    "single_smeared": "single view, smeared depth (monocular baseline, stands in for DepthAnything-V2)",
    "vggt_1view": "single view, VGGT (1 image) synthetic stand-in",
    "dust3r_1view": "single view, DUSt3R (1 image) synthetic stand-in",
}
DEFAULT_STRUCTURES = ("ground_truth", "fusion", "single_smeared")  # the paper's DFD table: VGER, DA-V2

# Synthetic stand-ins for the paper's single-image VGGT and DUSt3R rows: SingleViewDepth's
# error model (boundary smearing of disparity, x width; global depth scale; i.i.d. depth noise, m).
STAND_INS = {
    "vggt_1view": {"blur_sigma": 0.005, "depth_scale": 1.03, "depth_noise_std": 0.003},
    "dust3r_1view": {"blur_sigma": 0.015, "depth_scale": 0.97, "depth_noise_std": 0.005},
}
FORMAT = 1


def reconstruct_structure(case, structure: str, settings):
    """World points (M, 3) of ``structure`` for a ``benchmark.prepare_case`` case."""
    from vger_jax.evaluation import scene_suite as bench
    from vger_jax.host.interface import filter_by_confidence
    from vger_jax.host.offline import SingleViewDepth

    if structure == "ground_truth":
        return np.asarray(case.reference)
    if structure in STAND_INS:
        recon = SingleViewDepth(case.scene, seed=settings.seed, **STAND_INS[structure]).reconstruct(case.video)
        return np.asarray(filter_by_confidence(recon).points)
    if structure in bench.METHODS:
        return np.asarray(bench.reconstruct(case, structure, settings).points)
    raise ValueError(f"unknown structure {structure!r}; choose from {', '.join(PAPER_STRUCTURES)}")


def make_scene(name: str, seeds, structures, n_points: int, quick: bool) -> tuple[dict, dict]:
    """(arrays for the scene's NPZ, meta dict)."""
    from vger_jax.cloud import PointCloud, prepare_cloud
    from vger_jax.evaluation import scene_suite as bench

    arrays: dict = {}
    meta = {"scene": name, "seeds": list(seeds), "structures": list(structures), "n_points": n_points, "counts": {}}
    for seed in seeds:
        settings = (bench.BenchmarkSettings.quick if quick else bench.BenchmarkSettings)(seed=seed)
        case = bench.prepare_case(name, settings)
        arrays[f"s{seed}/gt_center"] = np.asarray(case.similarity.center, np.float64)
        arrays[f"s{seed}/gt_scale"] = np.asarray(case.similarity.scale, np.float64)
        meta.setdefault("settings", settings.to_dict())
        for structure in structures:
            world = reconstruct_structure(case, structure, settings)
            prepared, sim, report = prepare_cloud(
                PointCloud(points=world, source=f"{name}: {structure}"), n_points=n_points, seed=seed
            )
            arrays[f"s{seed}/{structure}/points"] = np.asarray(prepared.points, np.float32)
            arrays[f"s{seed}/{structure}/center"] = np.asarray(sim.center, np.float64)
            arrays[f"s{seed}/{structure}/scale"] = np.asarray(sim.scale, np.float64)
            meta["counts"][f"s{seed}/{structure}"] = {"n_cloud": int(len(world)), "n_points": int(len(prepared))}
    return arrays, meta


def load_scene(path: Path) -> tuple[dict, dict]:
    """(arrays, meta) of a scene NPZ written by this script; ValueError naming the file when
    it is not one."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError) as err:
        raise ValueError(f"{path}: not a readable paper-cloud NPZ ({err})") from err
    if "meta" not in arrays:
        raise ValueError(f"{path}: no 'meta' entry; make it with experiments/make_paper_clouds.py")
    meta = json.loads(str(arrays.pop("meta")))
    if meta.get("format") != FORMAT:
        raise ValueError(f"{path}: format {meta.get('format')!r}, expected {FORMAT}; remake it")
    for seed in meta["seeds"]:
        for structure in meta["structures"]:
            key = f"s{seed}/{structure}/points"
            if key not in arrays or arrays[key].ndim != 2 or arrays[key].shape[1] != 3:
                raise ValueError(f"{path}: missing or malformed {key}")
    return arrays, meta


def main(argv=None) -> dict:
    from vger_jax.scenes import SCENE_NAMES
    from vger_jax.storage import atomic_save_npz, atomic_write_json

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="folder for <scene>.npz and manifest.json")
    parser.add_argument("--quick", action="store_true", help="tiny images (the tests' setting), |P| = 500")
    parser.add_argument("--scenes", nargs="+", default=list(SCENE_NAMES), choices=SCENE_NAMES)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--baselines", action="store_true", help="also the VGGT / DUSt3R single-view stand-ins")
    parser.add_argument("--n-points", type=int, default=None, help="|P| (default 10 000, the paper's; 500 in --quick)")
    args = parser.parse_args(argv)
    watch = Stopwatch()
    structures = list(DEFAULT_STRUCTURES) + (list(STAND_INS) if args.baselines else [])
    n_points = args.n_points or (500 if args.quick else 10_000)
    args.out.mkdir(parents=True, exist_ok=True)
    manifest = {
        "format": FORMAT,
        "synthetic": True,
        "note": SYNTHETIC_BANNER,
        "commit": git_commit(),
        "mode": "quick" if args.quick else "full",
        "structures": {s: PAPER_STRUCTURES[s] for s in structures},
        "stand_ins": {s: STAND_INS[s] for s in structures if s in STAND_INS},
        "scenes": {},
    }
    for name in args.scenes:
        t = Stopwatch()
        arrays, meta = make_scene(name, args.seeds, structures, n_points, args.quick)
        meta.update(format=FORMAT, mode=manifest["mode"], commit=manifest["commit"], synthetic=True)
        path = atomic_save_npz(args.out / f"{name}.npz", meta=np.asarray(json.dumps(meta)), **arrays)
        manifest["scenes"][name] = {"file": path.name, "bytes": path.stat().st_size, "counts": meta["counts"]}
        small = min(c["n_points"] for c in meta["counts"].values())
        print(f"{name}: {path.stat().st_size / 1e6:.2f} MB, smallest |P| {small} ({t():.0f} s)", flush=True)
    manifest["wall_s"] = watch()
    atomic_write_json(args.out / "manifest.json", manifest)
    return manifest


if __name__ == "__main__":
    main()
