"""Exports: the iso-surface mesh (vertices on the level, a sphere's analytic radius, files that
read back), nerfstudio's transforms.json (required fields, the OpenGL convention against a
hand-built camera), the viser scene file, and settings read back from a manifest."""

import json
from pathlib import Path

import numpy as np
import pytest

from vger_jax.exports import (
    ManifestError,
    export_udf_mesh,
    export_video_transforms,
    export_viser_scene,
    image_from_manifest,
    nerfstudio_transforms,
    read_manifest,
    settings_from_manifest,
    udf_mesh,
    write_mesh,
)
from vger_jax.policy import sphere

DATA = Path(__file__).parent / "data"
RADIUS = 0.5
LEVEL = 0.08
BOX = (np.full(3, -0.8), np.full(3, 0.8))
RESOLUTION = 48
H = 1.6 / (RESOLUTION - 1)  # grid spacing
# Marching cubes interpolates linearly along grid edges: for |x| - r, whose second derivative
# across a shell of radius ρ is at most 1/ρ, the error on an edge of length h is <= h²/(8ρ).
# The inner shell (ρ = r − level) is the worst; float32 rounding is far below.
SPHERE_ISO_TOLERANCE = H**2 / (8 * (RADIUS - LEVEL))


def test_sphere_mesh_vertices_lie_on_the_level_at_the_analytic_radii():
    field = sphere((0.0, 0.0, 0.0), RADIUS)
    mesh = udf_mesh(field, level=LEVEL, lo=BOX[0], hi=BOX[1], resolution=RESOLUTION)
    assert len(mesh.vertices) > 1000 and mesh.spacing == pytest.approx(H)
    values = np.asarray(field(mesh.vertices.astype(np.float64)))
    assert np.max(np.abs(values - LEVEL)) <= SPHERE_ISO_TOLERANCE
    # The unsigned field's level set is two shells, at r − level and r + level.
    r = np.linalg.norm(mesh.vertices, axis=1)
    inner, outer = r[r < RADIUS], r[r > RADIUS]
    assert len(inner) > 100 and len(outer) > 100
    assert np.abs(inner - (RADIUS - LEVEL)).max() <= SPHERE_ISO_TOLERANCE
    assert np.abs(outer - (RADIUS + LEVEL)).max() <= SPHERE_ISO_TOLERANCE
    # Normals point towards larger distance: out of the outer shell, into the ball on the inner one.
    radial = mesh.vertices / r[:, None]
    dots = np.sum(mesh.normals * radial, axis=1)
    assert np.all(dots[r > RADIUS] > 0.9) and np.all(dots[r < RADIUS] < -0.9)
    # The faces are wound the same way (right-hand normals towards larger distance).
    tri = mesh.vertices[mesh.faces]
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    centre_r = np.linalg.norm(tri.mean(1), axis=1)
    outward = np.sum(face_n * tri.mean(1), axis=1) > 0
    assert np.all(outward[centre_r > RADIUS]) and not np.any(outward[centre_r < RADIUS])


@pytest.mark.parametrize("suffix", [".ply", ".obj", ".glb"])
def test_mesh_files_read_back_with_their_vertices_and_faces(tmp_path, suffix):
    import trimesh

    mesh = udf_mesh(sphere((0.0, 0.0, 0.0), RADIUS), level=LEVEL, lo=BOX[0], hi=BOX[1], resolution=24)
    path = write_mesh(tmp_path / f"surface{suffix}", mesh)
    back = trimesh.load(path, force="mesh", process=False)
    assert len(back.faces) == len(mesh.faces)
    assert len(back.vertices) == len(mesh.vertices)
    assert np.allclose(np.sort(back.vertices, axis=0), np.sort(mesh.vertices, axis=0), atol=1e-5)


def test_bad_mesh_requests_are_refused(tmp_path):
    field = sphere((0.0, 0.0, 0.0), RADIUS)
    empty = udf_mesh(field, level=5.0, lo=BOX[0], hi=BOX[1], resolution=8)
    assert len(empty.vertices) == 0
    with pytest.raises(ValueError, match="is empty"):
        write_mesh(tmp_path / "a.ply", empty)
    with pytest.raises(ValueError, match="written as .ply, .obj, .glb"):
        write_mesh(tmp_path / "a.stl", udf_mesh(field, level=LEVEL, lo=BOX[0], hi=BOX[1], resolution=8))
    with pytest.raises(ValueError, match="give the box"):
        udf_mesh(field)
    with pytest.raises(ValueError, match="must be finite and > 0"):
        udf_mesh(field, level=-0.1, lo=BOX[0], hi=BOX[1])


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """A tiny UDF fitted to points on a sphere of radius 0.5 m centred at (1, 2, 3)."""
    from vger_jax.cloud import PointCloud
    from vger_jax.udf import UDFConfig, fit_udf

    v = np.random.default_rng(0).normal(size=(600, 3))
    points = (np.array([1.0, 2.0, 3.0]) + RADIUS * v / np.linalg.norm(v, axis=1, keepdims=True)).astype(np.float32)
    config = UDFConfig(
        n_points=600,
        surface_batch=300,
        width=32,
        hidden_layers=2,
        steps=200,
        learning_rates=(1e-3, 3e-4),
        steps_per_chunk=100,
    )
    result = fit_udf(PointCloud(points), config)
    folder = tmp_path_factory.mktemp("fit")
    result.udf.save(folder, training_points=result.training_points)
    return folder, result.udf, points


# Marching cubes places a vertex by linear interpolation along a grid edge; the fitted SIREN
# (|grad f| ~ 1) bends on the grid's scale, so the field there misses the level by a fraction
# of a grid step h. Measured at 40 samples: max 0.25 h, p99 0.16 h, median 0.03 h; a vertex
# misplaced by a cell (a wrong origin or spacing) would miss by about h.
FITTED_ISO_TOLERANCE_CELLS = 0.5  # max over vertices, in grid steps
FITTED_ISO_MEDIAN_CELLS = 0.1


def test_fitted_udf_mesh_from_a_fit_folder_lies_on_its_level(fitted, tmp_path):
    folder, udf, points = fitted
    report = export_udf_mesh(folder, tmp_path / "udf.ply", resolution=40)
    assert report["vertices"] > 0 and report["level"] == pytest.approx(2 * report["spacing"])
    import trimesh

    vertices = np.asarray(trimesh.load(tmp_path / "udf.ply", force="mesh", process=False).vertices)
    assert len(vertices) == report["vertices"]
    values = np.asarray(udf(vertices.astype(np.float32)))
    error = np.abs(values - report["level"]) / report["spacing"]
    assert error.max() <= FITTED_ISO_TOLERANCE_CELLS and np.median(error) <= FITTED_ISO_MEDIAN_CELLS
    # The mesh is where the cloud is: in the cloud's own units, around its sphere.
    centre = np.array([1.0, 2.0, 3.0])
    assert np.median(np.abs(np.linalg.norm(vertices - centre, axis=1) - RADIUS)) < 3 * report["level"]
    # A UDF value works as well as its folder.
    assert export_udf_mesh(udf, tmp_path / "udf.glb", resolution=40)["vertices"] == report["vertices"]


# ---------------------------------------------------------------------------- nerfstudio


def hand_built_camera():
    """A camera at (0, 0, 3) looking down −z at the origin, image x along world +x, image up
    along world +y: in OpenCV axes x = (1, 0, 0), y (down) = (0, −1, 0), z (forward) = (0, 0, −1)."""
    from vger_jax.host.interface import Cameras

    c2w = np.eye(4)
    c2w[:3, :3] = np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]]).T  # columns: the camera's axes
    c2w[:3, 3] = (0.0, 0.0, 3.0)
    K = np.array([[100.0, 0, 32.0], [0, 110.0, 24.0], [0, 0, 1]])
    return Cameras(K=K[None], c2w=c2w[None], width=64, height=48)


def test_transforms_json_has_nerfstudio_fields_and_the_opengl_pose():
    cam = hand_built_camera()
    t = nerfstudio_transforms(cam, ["frames/000.png"], synthetic=True, source="test")
    for key in ("fl_x", "fl_y", "cx", "cy", "w", "h", "camera_model", "frames"):
        assert key in t
    assert (t["fl_x"], t["fl_y"], t["cx"], t["cy"], t["w"], t["h"]) == (100.0, 110.0, 32.0, 24.0, 64, 48)
    assert t["camera_model"] == "OPENCV" and t["frames"][0]["file_path"] == "frames/000.png"
    # OpenGL: x right, y up, z back; this camera is the canonical one, translated to z = 3.
    expected = np.eye(4)
    expected[2, 3] = 3.0
    M = np.array(t["frames"][0]["transform_matrix"])
    assert np.allclose(M, expected)
    # A world point projects to the same pixel through nerfstudio's ray convention
    # (direction = ((u − cx)/fx, −(v − cy)/fy, −1) in the OpenGL camera frame) as through K.
    p = np.array([0.3, -0.2, 0.5])
    x_cv = np.linalg.inv(cam.c2w[0]) @ np.append(p, 1.0)
    u_cv, v_cv = (cam.K[0] @ (x_cv[:3] / x_cv[2]))[:2]
    x_gl = np.linalg.inv(M) @ np.append(p, 1.0)
    u_gl = t["cx"] + t["fl_x"] * x_gl[0] / -x_gl[2]
    v_gl = t["cy"] - t["fl_y"] * x_gl[1] / -x_gl[2]
    assert np.allclose([u_gl, v_gl], [u_cv, v_cv])


def test_varying_intrinsics_go_per_frame():
    from vger_jax.host.cameras import camera_path, look_at_camera

    cams = camera_path("zoom-in", 4, look_at_camera((0.0, -2.0, 0.5), (0.0, 0.0, 0.5), 32, 32), (0.0, 0.0, 0.5))
    t = nerfstudio_transforms(cams, [f"{i}.png" for i in range(4)])
    assert "fl_x" not in t and all("fl_x" in f and "cy" in f for f in t["frames"])
    assert t["frames"][0]["fl_x"] < t["frames"][-1]["fl_x"]
    with pytest.raises(ValueError, match="4 cameras but 3 image paths"):
        nerfstudio_transforms(cams, ["a", "b", "c"])


def test_video_folder_transforms_point_at_its_frames(tmp_path):
    from vger_jax.host.cameras import camera_path, look_at_camera
    from vger_jax.storage import atomic_save_npz, atomic_write_json

    cams = camera_path("orbit", 3, look_at_camera((0.0, -2.0, 0.5), (0.0, 0.0, 0.5), 16, 16), (0.0, 0.0, 0.5))
    video = tmp_path / "run" / "video"
    names = [f"{i:03d}.png" for i in range(3)]
    atomic_write_json(video / "video.json", {"frames": names, "synthetic": True, "source": "test"})
    atomic_save_npz(video / "cameras.npz", K=cams.K, c2w=cams.c2w, width=np.asarray(16), height=np.asarray(16))
    t = json.loads(export_video_transforms(video).read_text())
    assert [f["file_path"] for f in t["frames"]] == [f"frames/{n}" for n in names]
    root = json.loads(export_video_transforms(video, tmp_path / "run").read_text())  # beside the run folder
    assert root["frames"][1]["file_path"] == "video/frames/001.png"
    assert np.allclose(np.array(root["frames"][2]["transform_matrix"]), cams.c2w[2] @ np.diag([1, -1, -1, 1]))
    (video / "cameras.npz").unlink()
    with pytest.raises(ValueError, match="no cameras.npz"):
        export_video_transforms(video)


# ---------------------------------------------------------------------------- viser scene


def _decode_viser(path: Path) -> dict:
    import msgspec
    import zstandard

    blob = path.read_bytes()
    inner = int.from_bytes(blob[:8], "little")
    raw = zstandard.ZstdDecompressor().decompress(blob[8:], max_output_size=inner)
    n = int.from_bytes(raw[:8], "little")
    return msgspec.msgpack.decode(raw[8 : 8 + n])


def test_scene_file_of_a_run_folder_holds_its_parts_and_motion(tmp_path, fitted):
    from vger_jax.cloud import PointCloud, save_cloud
    from vger_jax.storage import atomic_save_npz

    folder, udf, points = fitted
    run = tmp_path / "run"
    save_cloud(run / "cloud" / "cloud.ply", PointCloud(points))
    udf.save(run / "udf", training_points=points)
    t = np.linspace(0.0, 1.0, 21)[None, :, None]
    traj = np.array([1.0, 2.0, 2.2]) + t * np.array([[0.0, 0.0, 1.6], [0.3, 0.0, 1.6]])[:, None, :]  # (2, 21, 3)
    atomic_save_npz(
        run / "rollout" / "trajectories.npz",
        trajectories=traj,
        starts=traj[:, 0],
        goal=traj[0, -1],
        reached_step=np.array([20, -1]),
        min_distance=np.array([0.1, 0.1]),
    )
    report = export_viser_scene(run, frames=5, seconds=1.0, mesh_resolution=24)
    assert Path(report["viser"]).is_file() and Path(report["html"]).is_file()
    assert set(report["parts"]) >= {"fused cloud", "UDF", "rollouts"} and report["frames"] == 5
    meta = _decode_viser(Path(report["viser"]))
    kinds = [m[1]["type"] for m in meta["messages"]]
    assert meta["durationSeconds"] == pytest.approx(1.0)
    assert kinds.count("PointCloudMessage") >= 3 and "MeshMessage" in kinds and "LineSegmentsMessage" in kinds
    times = [m[0] for m in meta["messages"]]
    assert times == sorted(times) and times[-1] > 0.5  # the heads move during playback
    page = Path(report["html"]).read_text()
    assert "__VISER_EMBED_DATA__" in page and len(page) > 100_000
    with pytest.raises(FileNotFoundError):
        export_viser_scene(tmp_path / "missing")


# ---------------------------------------------------------------------------- manifest


def test_settings_from_the_smoke_demo_manifest_rebuild_the_same_settings():
    """tests/data/smoke_manifest.json was written by `vger demo --smoke` (the cabinet scene)."""
    from vger_jax.pipeline import RunSettings

    manifest = read_manifest(DATA / "smoke_manifest.json")
    settings = settings_from_manifest(manifest)
    again = RunSettings.from_dict(settings)  # nested: the stage configs are dicts in the manifest
    assert json.loads(json.dumps(again.to_dict())) == manifest["settings"]  # as the manifest writes it
    assert again == RunSettings.from_dict(settings_from_manifest(json.loads(json.dumps(manifest))))
    assert image_from_manifest(manifest) is None and settings["scene"] == "cabinet"


def test_bad_manifests_are_refused_with_the_file_named(tmp_path):
    with pytest.raises(ManifestError, match="no manifest"):
        read_manifest(tmp_path)
    (tmp_path / "manifest.json").write_text("{not json")
    with pytest.raises(ManifestError, match="manifest.json: corrupt JSON"):
        read_manifest(tmp_path)
    (tmp_path / "manifest.json").write_text(json.dumps({"format_version": 99, "settings": {}}))
    with pytest.raises(ManifestError, match="format_version 99"):
        read_manifest(tmp_path / "manifest.json")
    with pytest.raises(ManifestError, match="no 'settings'"):
        settings_from_manifest({"format_version": 1})
