"""Point-cloud files: round trips per format, agreement with open3d, and every bad input."""

from __future__ import annotations

import importlib.util
import struct
import sys
from pathlib import Path

import numpy as np
import pytest

from vger_jax._env import import_open3d
from vger_jax.cloud import (
    CloudError,
    PointCloud,
    default_cloud_path,
    drop_nonfinite,
    load_cloud,
    save_cloud,
)

ASCII_RTOL = 1e-6  # text formats print >= 9 significant digits; float32 needs 9 to round-trip
O3D_ASCII_PLY_RTOL = 1e-5  # open3d's own ascii PLY writer prints only 6 significant digits

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture
def cloud(rng):
    n = 257
    return PointCloud(
        points=rng.normal(size=(n, 3)).astype(np.float32) * np.float32(3.0),
        colors=rng.integers(0, 256, size=(n, 3)).astype(np.uint8),
        confidence=rng.random(n).astype(np.float32) * 5,
    )


def _o3d():
    return import_open3d()


# ----------------------------------------------------------------------------- round trips

FULL_FORMATS = [  # (suffix, save kwargs, exact): formats that keep colours and confidence
    (".ply", {}, True),
    (".ply", {"ascii": True}, False),
    (".pcd", {}, True),
    (".pcd", {"compressed": False}, True),
    (".pcd", {"ascii": True}, False),
    (".npz", {}, True),
]


@pytest.mark.parametrize("suffix, kwargs, exact", FULL_FORMATS)
def test_round_trip_keeps_points_colors_confidence(tmp_path, cloud, suffix, kwargs, exact):
    path = save_cloud(tmp_path / f"c{suffix}", cloud, **kwargs)
    back = load_cloud(path)
    assert back.source == str(path)
    assert back.points.dtype == np.float32 and back.points.shape == cloud.points.shape
    if exact:
        np.testing.assert_array_equal(back.points, cloud.points)
        np.testing.assert_array_equal(back.confidence, cloud.confidence)
    else:
        np.testing.assert_allclose(back.points, cloud.points, rtol=ASCII_RTOL, atol=1e-7)
        np.testing.assert_allclose(back.confidence, cloud.confidence, rtol=ASCII_RTOL, atol=1e-7)
    np.testing.assert_array_equal(back.colors, cloud.colors)


@pytest.mark.parametrize("suffix", [".xyz", ".txt"])
def test_text_round_trip_keeps_positions(tmp_path, cloud, suffix):
    back = load_cloud(save_cloud(tmp_path / f"c{suffix}", cloud))
    np.testing.assert_allclose(back.points, cloud.points, rtol=ASCII_RTOL, atol=1e-7)
    assert back.colors is None and back.confidence is None


def test_positions_only_round_trip(tmp_path, cloud):
    bare = PointCloud(cloud.points)
    for suffix in (".ply", ".pcd", ".npz"):
        back = load_cloud(save_cloud(tmp_path / f"bare{suffix}", bare))
        np.testing.assert_array_equal(back.points, bare.points)
        assert back.colors is None and back.confidence is None


def test_pcd_default_is_binary_compressed(tmp_path, cloud):
    path = save_cloud(tmp_path / "c.pcd", cloud)
    assert b"DATA binary_compressed" in path.read_bytes()[:400]
    path = save_cloud(tmp_path / "d.pcd", cloud, compressed=False)
    assert b"DATA binary\n" in path.read_bytes()[:400]


def test_save_leaves_no_temporary_files(tmp_path, cloud):
    for suffix in (".ply", ".pcd", ".xyz", ".npz"):
        save_cloud(tmp_path / f"c{suffix}", cloud)
        save_cloud(tmp_path / f"c{suffix}", cloud)  # overwrite in place
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.npz", "c.pcd", "c.ply", "c.xyz"]


def test_load_with_external_confidence_replaces_the_files(tmp_path, cloud):
    path = save_cloud(tmp_path / "c.ply", cloud)
    conf = np.arange(len(cloud), dtype=np.float64)
    back = load_cloud(path, confidence=conf)
    np.testing.assert_array_equal(back.confidence, conf.astype(np.float32))


# --------------------------------------------------------------- PLY against open3d, variants


@pytest.mark.parametrize("ascii", [False, True])
def test_our_ply_reads_the_same_in_open3d(tmp_path, cloud, ascii):
    path = save_cloud(tmp_path / "c.ply", cloud, ascii=ascii)
    ref = _o3d().io.read_point_cloud(str(path))
    np.testing.assert_allclose(np.asarray(ref.points), cloud.points, rtol=ASCII_RTOL, atol=1e-7)
    np.testing.assert_array_equal(np.rint(np.asarray(ref.colors) * 255), cloud.colors)
    tref = _o3d().t.io.read_point_cloud(str(path))
    ref_conf = tref.point["confidence"].numpy()[:, 0]
    np.testing.assert_allclose(ref_conf, cloud.confidence, rtol=ASCII_RTOL)


@pytest.mark.parametrize("ascii", [False, True])
def test_open3d_ply_reads_the_same_here(tmp_path, rng, ascii):
    o3d = _o3d()
    pts = rng.normal(size=(100, 3))  # float64: open3d's legacy writer stores doubles
    rgb = rng.random((100, 3))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pcd.colors = o3d.utility.Vector3dVector(rgb)
    path = tmp_path / "o3d.ply"
    assert o3d.io.write_point_cloud(str(path), pcd, write_ascii=ascii)
    back = load_cloud(path)
    ref = o3d.io.read_point_cloud(str(path))
    # open3d's ascii PLY writer prints %g, 6 significant digits: compare with what it reads.
    np.testing.assert_array_equal(back.points, np.asarray(ref.points).astype(np.float32))
    np.testing.assert_allclose(back.points, pts, rtol=O3D_ASCII_PLY_RTOL, atol=1e-9)
    ref_colors = np.rint(np.asarray(ref.colors) * 255).astype(np.uint8)
    np.testing.assert_array_equal(back.colors, ref_colors)


def _write_ply(path, fmt, props, rows, extra_header="", trailer=b""):
    """A hand-written PLY: props = [(ply type, name)], rows = list of tuples."""
    header = f"ply\nformat {fmt} 1.0\nelement vertex {len(rows)}\n"
    header += "".join(f"property {t} {n}\n" for t, n in props) + extra_header + "end_header\n"
    if fmt == "ascii":
        body = "".join(" ".join(str(v) for v in r) + "\n" for r in rows).encode()
    else:
        codes = {"float": "f4", "double": "f8", "uchar": "u1", "int": "i4", "ushort": "u2"}
        endian = "<" if fmt == "binary_little_endian" else ">"
        dt = np.dtype([(n, endian + codes[t]) for t, n in props])
        body = np.array([tuple(r) for r in rows], dtype=dt).tobytes()
    path.write_bytes(header.encode() + body + trailer)
    return path


@pytest.mark.parametrize("name", ["confidence", "quality", "scalar_confidence", "scalar_Score"])
def test_ply_confidence_property_names(tmp_path, name):
    rows = [(0.0, 1.0, 2.0, 0.5), (1.0, 2.0, 3.0, 0.25)]
    props = [("float", "x"), ("float", "y"), ("float", "z"), ("float", name)]
    path = _write_ply(tmp_path / "q.ply", "ascii", props, rows)
    np.testing.assert_array_equal(load_cloud(path).confidence, [0.5, 0.25])


def test_big_endian_ply_with_double_coordinates(tmp_path):
    rows = [(0.1, -2.5, 3.0, 10, 20, 30), (1e-3, 4.0, -7.25, 255, 0, 128)]
    props = [("double", "x"), ("double", "y"), ("double", "z"),
             ("uchar", "red"), ("uchar", "green"), ("uchar", "blue")]  # fmt: skip
    back = load_cloud(_write_ply(tmp_path / "be.ply", "binary_big_endian", props, rows))
    np.testing.assert_array_equal(back.points, np.array([r[:3] for r in rows], np.float32))
    np.testing.assert_array_equal(back.colors, [[10, 20, 30], [255, 0, 128]])


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian"])
def test_mesh_ply_gives_its_vertices(tmp_path, fmt):
    rows = [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)]
    props = [("float", "x"), ("float", "y"), ("float", "z")]
    face = "element face 1\nproperty list uchar int vertex_indices\n"
    trailer = b"3 0 1 2\n" if fmt == "ascii" else struct.pack("<Biii", 3, 0, 1, 2)
    path = _write_ply(tmp_path / "mesh.ply", fmt, props, rows, extra_header=face, trailer=trailer)
    np.testing.assert_array_equal(load_cloud(path).points, np.array(rows, np.float32))


# ----------------------------------------------------------------------------------- PCD


def _organised_points(rng, width=640, height=480):
    pts = rng.random((height * width, 3)).astype(np.float32)
    invalid = rng.random(height * width) < 0.3
    pts[invalid] = np.nan
    return pts, invalid


def test_organised_binary_pcd_with_nan_pixels(tmp_path, rng):
    # Written by hand: open3d's writer always emits HEIGHT 1.
    pts, invalid = _organised_points(rng)
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z\n"
        "SIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 640\nHEIGHT 480\n"
        "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 307200\nDATA binary\n"
    )
    path = tmp_path / "organised.pcd"
    path.write_bytes(header.encode() + pts.astype("<f4").tobytes())
    per_pixel = rng.random(640 * 480).astype(np.float32)
    cloud = load_cloud(path, confidence=per_pixel)
    assert len(cloud) == 640 * 480  # organised layout kept, NaN pixels included
    assert cloud.grid == (480, 640)  # the pixel grid, for the flying-pixel filter
    np.testing.assert_array_equal(np.isnan(cloud.points).any(axis=1), invalid)
    clean = drop_nonfinite(cloud)
    assert len(clean) == int((~invalid).sum())
    np.testing.assert_array_equal(clean.points, pts[~invalid])
    np.testing.assert_array_equal(clean.confidence, per_pixel[~invalid])


def test_organised_binary_compressed_pcd_with_nan_pixels(tmp_path, rng):
    o3d = _o3d()
    pts, invalid = _organised_points(rng)
    path = tmp_path / "organised_c.pcd"
    assert o3d.t.io.write_point_cloud(str(path), o3d.t.geometry.PointCloud(o3d.core.Tensor(pts)), compressed=True)
    data = path.read_bytes()
    assert b"DATA binary_compressed" in data[:400]
    # Make it organised: the header is text, the compressed block does not depend on it.
    data = data.replace(b"WIDTH 307200\nHEIGHT 1\n", b"WIDTH 640\nHEIGHT 480\n", 1)
    path.write_bytes(data)
    cloud = load_cloud(path)
    assert len(cloud) == 640 * 480 and cloud.grid == (480, 640)
    np.testing.assert_array_equal(np.isnan(cloud.points).any(axis=1), invalid)
    np.testing.assert_array_equal(drop_nonfinite(cloud).points, pts[~invalid])
    assert drop_nonfinite(cloud).grid is None  # rows removed: no longer a grid


@pytest.mark.parametrize("suffix, kwargs", [(".pcd", {}), (".pcd", {"ascii": True}), (".npz", {})])
def test_organised_round_trip_keeps_the_grid(tmp_path, rng, suffix, kwargs):
    pts, _ = _organised_points(rng)
    cloud = PointCloud(points=pts, confidence=rng.random(len(pts)), grid=(480, 640))
    back = load_cloud(save_cloud(tmp_path / f"org{suffix}", cloud, **kwargs))
    assert back.grid == (480, 640)
    np.testing.assert_array_equal(np.isnan(back.points), np.isnan(pts))
    np.testing.assert_allclose(back.points, cloud.points, rtol=ASCII_RTOL)


def test_npz_grid_from_the_points_shape_and_several_images(tmp_path, rng):
    images = rng.normal(size=(3, 4, 5, 3)).astype(np.float32)
    path = tmp_path / "views.npz"
    np.savez(path, points=images, confidence=np.ones((3, 4, 5)))
    cloud = load_cloud(path)
    assert cloud.grid == (4, 5) and cloud.n_images == 3 and cloud.confidence is not None
    np.testing.assert_array_equal(cloud.grid_points(), images)
    back = load_cloud(save_cloud(tmp_path / "again.npz", cloud))
    assert back.grid == (4, 5) and back.n_images == 3
    # A PLY or text file has no grid, nor does a several-image PCD (open3d writes HEIGHT 1).
    for suffix in (".ply", ".xyz", ".pcd"):
        assert load_cloud(save_cloud(tmp_path / f"flat{suffix}", cloud)).grid is None


def test_bad_npz_grid(tmp_path):
    path = tmp_path / "bad_grid.npz"
    np.savez(path, points=np.zeros((12, 3)), grid=np.array([5, 5]))
    _assert_cloud_error(path, "whole 5 x 5 images")
    np.savez(path, points=np.zeros((12, 3)), grid=np.array([1.5, 2.0]))
    _assert_cloud_error(path, "'grid' must be two integers")
    np.savez(path, points=np.zeros((3, 4, 3)), grid=np.array([4, 3]))
    _assert_cloud_error(path, "disagrees")


# ------------------------------------------------------------------------------ bad inputs


def _assert_cloud_error(path, *words, **kwargs):
    with pytest.raises(CloudError) as err:
        load_cloud(path, **kwargs)
    message = str(err.value)
    assert str(path) in message, message
    for word in words:
        assert word in message, message


def test_missing_file(tmp_path):
    _assert_cloud_error(tmp_path / "nope.ply", "no such file")


def test_directory(tmp_path):
    (tmp_path / "d.ply").mkdir()
    _assert_cloud_error(tmp_path / "d.ply", "directory")


def test_unknown_extension(tmp_path):
    path = tmp_path / "c.obj"
    path.write_text("v 0 0 0\n")
    _assert_cloud_error(path, "unknown extension", ".ply")


@pytest.mark.parametrize("suffix", [".ply", ".pcd", ".xyz", ".npz"])
def test_empty_file(tmp_path, suffix):
    path = tmp_path / f"empty{suffix}"
    path.write_bytes(b"")
    _assert_cloud_error(path, "empty file")


@pytest.mark.parametrize("suffix", [".ply", ".pcd", ".npz"])
def test_garbage_file(tmp_path, suffix):
    path = tmp_path / f"garbage{suffix}"
    path.write_bytes(b"this is not a point cloud\n" * 20)
    _assert_cloud_error(path, "corrupt")


@pytest.mark.parametrize("ascii", [False, True])
def test_truncated_ply(tmp_path, cloud, ascii):
    # open3d's reader warns on these but returns all N points, the missing ones zero.
    path = save_cloud(tmp_path / "t.ply", cloud, ascii=ascii)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 200])
    _assert_cloud_error(path, "truncated")


@pytest.mark.parametrize("kwargs", [{"ascii": True}, {"compressed": False}, {"compressed": True}])
def test_truncated_pcd(tmp_path, cloud, kwargs):
    # The ascii case is the dangerous one: open3d returns zeros for the lost rows silently.
    path = save_cloud(tmp_path / "t.pcd", cloud, **kwargs)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 200])
    _assert_cloud_error(path, "truncated")


def test_truncated_xyz_line(tmp_path):
    path = tmp_path / "t.xyz"
    path.write_text("0 0 0\n1 1 1\n2 2\n")
    _assert_cloud_error(path, "corrupt")


def test_xyz_extra_columns_and_comments(tmp_path):
    path = tmp_path / "extra.xyz"
    path.write_text("# x y z r g b\n0 1 2 255 0 0\n3 4 5 0 255 0\n")
    np.testing.assert_array_equal(load_cloud(path).points, [[0, 1, 2], [3, 4, 5]])


def test_no_points(tmp_path):
    path = tmp_path / "comments.xyz"
    path.write_text("# nothing here\n")
    _assert_cloud_error(path, "no points")
    xyz = [("float", "x"), ("float", "y"), ("float", "z")]
    path = _write_ply(tmp_path / "zero.ply", "binary_little_endian", xyz, [])
    _assert_cloud_error(path, "no points")


def test_all_points_nan(tmp_path):
    path = tmp_path / "nan.npz"
    np.savez(path, points=np.full((10, 3), np.nan, np.float32))
    _assert_cloud_error(path, "non-finite")


def test_npz_without_points(tmp_path):
    path = tmp_path / "p.npz"
    np.savez(path, xyz=np.zeros((3, 3)))
    _assert_cloud_error(path, "'points'")


def test_wrong_confidence_length(tmp_path, cloud):
    path = save_cloud(tmp_path / "c.ply", PointCloud(cloud.points))
    _assert_cloud_error(path, "confidence", confidence=np.ones(len(cloud) - 1))
    path = tmp_path / "bad_conf.npz"
    np.savez(path, points=cloud.points, confidence=np.ones(3))
    _assert_cloud_error(path, "confidence")


def test_wrong_points_shape_in_npz(tmp_path):
    path = tmp_path / "flat.npz"
    np.savez(path, points=np.zeros((4, 2)))
    _assert_cloud_error(path, "(N, 3)")


def test_save_rejects_bad_requests(tmp_path, cloud):
    with pytest.raises(CloudError, match="unknown extension"):
        save_cloud(tmp_path / "c.obj", cloud)
    with pytest.raises(CloudError, match="empty"):
        save_cloud(tmp_path / "c.ply", cloud.select(np.zeros(len(cloud), bool)))
    with pytest.raises(CloudError, match="PLY-only"):
        save_cloud(tmp_path / "c.pcd", cloud, comments=("hello",))


# ------------------------------------------------------------------------ PointCloud itself


def test_point_cloud_coerces_and_validates(rng):
    pc = PointCloud(points=rng.random((4, 3)), colors=np.full((4, 3), 0.5), confidence=[[1], [2], [3], [4]])
    assert pc.points.dtype == np.float32 and pc.colors.dtype == np.uint8
    np.testing.assert_array_equal(pc.colors, 128)
    assert pc.confidence.shape == (4,)
    with pytest.raises(ValueError):  # read-only: a frozen cloud cannot change underfoot
        pc.points[0, 0] = 1.0
    with pytest.raises(CloudError, match="shape"):
        PointCloud(points=np.zeros((4, 2)), source="x.ply")
    with pytest.raises(CloudError, match="x.ply"):
        PointCloud(points=np.zeros((4, 3)), confidence=np.zeros(5), source="x.ply")
    with pytest.raises(CloudError, match=r"\[0, 1\]"):
        PointCloud(points=np.zeros((1, 3)), colors=[[2.0, 0.0, 0.0]])


def test_select_keeps_attributes_aligned(cloud):
    mask = cloud.confidence > 2.5
    sub = cloud.select(mask)
    np.testing.assert_array_equal(sub.points, cloud.points[mask])
    np.testing.assert_array_equal(sub.colors, cloud.colors[mask])
    np.testing.assert_array_equal(sub.confidence, cloud.confidence[mask])
    idx = np.array([5, 0, 3])
    np.testing.assert_array_equal(cloud.select(idx).confidence, cloud.confidence[idx])
    with pytest.raises(CloudError):
        cloud.select(np.ones(3, bool))
    with pytest.raises(CloudError):
        cloud.select([len(cloud)])


# --------------------------------------------------------------------------- default cloud


def test_default_cloud_is_the_scripts_output(monkeypatch):
    path = default_cloud_path()
    assert path.stat().st_size < 200_000
    data = path.read_bytes()
    header = data[: data.find(b"end_header")].decode()
    assert "format binary_little_endian" in header
    assert "comment synthetic: vger_jax default cloud" in header
    cloud = load_cloud(path)
    assert len(cloud) == 10_000 and cloud.colors is not None
    extent = cloud.points.max(axis=0) - cloud.points.min(axis=0)
    assert 0.5 < extent.max() < 1.5  # metres, a tabletop

    script_path = REPO / "experiments" / "make_default_cloud.py"
    spec = importlib.util.spec_from_file_location("make_default_cloud", script_path)
    script = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, spec.name, script)  # dataclasses look their module up
    spec.loader.exec_module(script)
    again = script.sample_scene(10_000, seed=0)  # deterministic: same points as shipped
    np.testing.assert_array_equal(again.points, cloud.points)
    np.testing.assert_array_equal(again.colors, cloud.colors)
