"""Reading and writing point clouds: PLY, PCD, XYZ/TXT and NPZ.

Format notes, and why each reader is what it is:

* PLY is parsed here with numpy (ascii, binary little- and big-endian). open3d's reader drops
  extra vertex properties (so a ``confidence`` column would be lost), and on a truncated file
  it prints a warning yet returns the full header count of points, the missing ones zero.
  Confidence is read from the first vertex property named ``confidence``, ``quality``,
  ``scalar_confidence`` or ``scalar_*``, in that order. Only the ``vertex`` element is read, so
  a mesh PLY gives its vertices.
* PCD (ascii, binary, binary_compressed) is read by open3d's tensor reader, which keeps extra
  fields such as ``confidence``; its header is checked here first, because open3d returns
  zeros for the missing rows of a truncated ascii PCD without a word. NaN points are kept:
  an organised W x H cloud loads as N = W * H points, row-major, so a per-pixel confidence
  passed alongside it stays aligned, with ``PointCloud.grid = (H, W)`` (HEIGHT > 1), which
  the flying-pixel filter needs. ``drop_nonfinite`` (first stage of ``prepare_cloud``)
  removes them. Writing keeps the grid of a one-image cloud (open3d writes HEIGHT 1; the
  header is set to WIDTH W, HEIGHT H).
* XYZ / TXT: whitespace-separated text, one point a line, the first three columns x y z;
  further columns are ignored and ``#`` starts a comment. Written with 9 significant digits,
  which round-trips float32 exactly. Only positions are written.
* NPZ: arrays ``points`` (N, 3), optional ``colors`` (N, 3) and ``confidence`` (N,). An
  organised scan: ``points`` (H, W, 3) or (V, H, W, 3) (V images one after another; colours
  and confidence of the same leading shape), or (N, 3) with ``grid`` = [H, W], as
  ``save_cloud`` writes it.
* PLY and XYZ/TXT have no pixel grid: an organised scan saved so loads unorganised (its NaN
  rows, if kept, still make ``UDFConfig.quick`` run the sparse-point filter).

Every write is atomic: a temporary file in the destination folder, then a rename.
"""

from __future__ import annotations

import contextlib
import io as _io
import os
import struct
import tempfile
import warnings
import zipfile
from pathlib import Path

import numpy as np

from vger_jax.cloud.types import CloudError, PointCloud
from vger_jax.storage import atomic_save_npz, atomic_write_bytes

READ_EXTENSIONS = (".ply", ".pcd", ".xyz", ".txt", ".npz")
WRITE_EXTENSIONS = (".ply", ".pcd", ".xyz", ".txt", ".npz")

# First match wins; the ``scalar_`` prefix is how CloudCompare names per-point scalar fields.
CONFIDENCE_NAMES = ("confidence", "quality", "scalar_confidence")
CONFIDENCE_PREFIX = "scalar_"

_DEFAULT_CLOUD = Path(__file__).resolve().parent.parent / "data" / "default_cloud.ply"


def default_cloud_path() -> Path:
    """The shipped synthetic tabletop cloud (10 000 points, metres, with colours)."""
    return _DEFAULT_CLOUD


def _fail(path: Path, problem: str) -> CloudError:
    return CloudError(f"cannot read point cloud '{path}': {problem}")


def _pick_confidence(names) -> str | None:
    names = list(names)
    for name in CONFIDENCE_NAMES:
        if name in names:
            return name
    return next((n for n in names if n.startswith(CONFIDENCE_PREFIX)), None)


def _colors_from_channels(channels: np.ndarray) -> np.ndarray:
    """(N, 3) colour channels of any numeric type -> (N, 3) uint8."""
    if channels.dtype == np.uint8:
        return channels
    if np.issubdtype(channels.dtype, np.floating):
        c = channels.astype(np.float64)
        # Most writers store float colours in [0, 1]; some store 0..255 in a float.
        if c.size and np.nanmax(c) > 1.0:
            c = c / 255.0
        return np.rint(np.clip(np.nan_to_num(c), 0.0, 1.0) * 255.0).astype(np.uint8)
    if channels.dtype.itemsize > 1 and channels.size and channels.max() > 255:
        return np.rint(channels.astype(np.float64) / 257.0).astype(np.uint8)  # 16-bit colour
    return np.clip(channels, 0, 255).astype(np.uint8)


# --------------------------------------------------------------------------------------- PLY

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip


def _parse_ply_header(path: Path, data: bytes):
    """-> (format, [(element, count, [(prop, type_code | None for lists)])], data offset)."""
    if not data.startswith(b"ply"):
        raise _fail(path, "not a PLY file (no 'ply' magic line); corrupt or unsupported")
    end = data.find(b"end_header")
    if end < 0:
        raise _fail(path, "PLY header has no 'end_header' line; corrupt or truncated")
    newline = data.find(b"\n", end)
    offset = len(data) if newline < 0 else newline + 1
    fmt = None
    elements: list = []
    for raw in data[:end].decode("ascii", errors="replace").splitlines()[1:]:
        words = raw.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        try:
            if words[0] == "format":
                fmt = words[1]
            elif words[0] == "element":
                elements.append((words[1], int(words[2]), []))
            elif words[0] == "property":
                if words[1] == "list":
                    elements[-1][2].append((words[4], None))
                else:
                    elements[-1][2].append((words[2], _PLY_TYPES[words[1]]))
            else:
                raise ValueError(f"unknown keyword {words[0]!r}")
        except (IndexError, ValueError, KeyError) as err:
            raise _fail(path, f"malformed PLY header line {raw.strip()!r} ({err})") from err
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise _fail(path, f"unsupported PLY format {fmt!r}")
    return fmt, elements, offset


def _read_ply(path: Path):
    data = path.read_bytes()
    fmt, elements, offset = _parse_ply_header(path, data)
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise _fail(path, f"PLY has no 'vertex' element (elements: {names})")
    k = names.index("vertex")
    _, count, props = elements[k]
    prop_names = [p[0] for p in props]
    if not {"x", "y", "z"} <= set(prop_names):
        raise _fail(path, f"PLY vertex element lacks x, y, z (properties: {prop_names})")
    if any(code is None for _, code in props):
        raise _fail(path, "unsupported PLY: list property inside the vertex element")
    if fmt == "ascii":
        text = data[offset:].decode("ascii", errors="replace")
        lines = [ln for ln in text.splitlines() if ln.strip()]
        before = sum(e[1] for e in elements[:k])
        rows = lines[before : before + count]
        if len(rows) < count:
            raise _fail(path, f"truncated: header declares {count} vertices, file has {len(rows)} rows")
        try:
            if count:
                table = np.loadtxt(rows, dtype=np.float64, ndmin=2)
            else:
                table = np.zeros((0, len(props)))
        except ValueError as err:
            raise _fail(path, f"corrupt ascii PLY vertex rows ({err})") from err
        if table.shape != (count, len(props)):
            raise _fail(
                path,
                f"corrupt ascii PLY: vertex rows have {table.shape[1]} values, header declares {len(props)} properties",
            )
        columns = {name: table[:, i] for i, name in enumerate(prop_names)}
        types = {name: code for name, code in props}
    else:
        endian = "<" if fmt == "binary_little_endian" else ">"
        for name, n, eprops in elements[:k]:
            if any(code is None for _, code in eprops):
                raise _fail(path, f"unsupported binary PLY: list element {name!r} precedes vertices")
            offset += n * sum(np.dtype(code).itemsize for _, code in eprops)
        try:
            dtype = np.dtype([(name, endian + code) for name, code in props])
        except ValueError as err:  # duplicate names
            raise _fail(path, f"malformed PLY vertex properties ({err})") from err
        need, have = count * dtype.itemsize, max(len(data) - offset, 0)
        if have < need:
            raise _fail(
                path,
                f"truncated: header declares {count} vertices ({need} bytes), file holds {have} bytes of vertex data",
            )
        table = np.frombuffer(data, dtype=dtype, count=count, offset=offset)
        columns = {name: table[name] for name in prop_names}
        types = {name: code for name, code in props}

    points = np.stack([columns["x"], columns["y"], columns["z"]], axis=1)
    colors = None
    rgb_names = (("red", "green", "blue"), ("diffuse_red", "diffuse_green", "diffuse_blue"))
    for channel_names in rgb_names:
        if set(channel_names) <= set(prop_names):
            channels = np.stack([columns[c] for c in channel_names], axis=1)
            channels = channels.astype(np.dtype(types[channel_names[0]]))
            colors = _colors_from_channels(channels)
            break
    conf_name = _pick_confidence(prop_names)
    confidence = None if conf_name is None else columns[conf_name]
    return points, colors, confidence, None  # PLY has no pixel grid


def _ply_bytes(cloud: PointCloud, ascii: bool, comments) -> bytes:
    fields = [("x", "<f4", "float"), ("y", "<f4", "float"), ("z", "<f4", "float")]
    if cloud.colors is not None:
        fields += [("red", "u1", "uchar"), ("green", "u1", "uchar"), ("blue", "u1", "uchar")]
    if cloud.confidence is not None:
        fields.append(("confidence", "<f4", "float"))
    header = ["ply", "format " + ("ascii" if ascii else "binary_little_endian") + " 1.0"]
    header += [f"comment {c}" for c in comments]
    header.append(f"element vertex {len(cloud)}")
    header += [f"property {ply_type} {name}" for name, _, ply_type in fields]
    header.append("end_header")
    head = ("\n".join(header) + "\n").encode("ascii")

    table = np.empty(len(cloud), dtype=[(name, code) for name, code, _ in fields])
    table["x"], table["y"], table["z"] = cloud.points.T
    if cloud.colors is not None:
        table["red"], table["green"], table["blue"] = cloud.colors.T
    if cloud.confidence is not None:
        table["confidence"] = cloud.confidence
    if not ascii:
        return head + table.tobytes()
    buf = _io.StringIO()
    # %.9g round-trips float32 exactly.
    np.savetxt(buf, table, fmt=["%.9g" if code.endswith("f4") else "%d" for _, code, _ in fields])
    return head + buf.getvalue().encode("ascii")


# --------------------------------------------------------------------------------------- PCD


def _check_pcd(path: Path, data: bytes) -> tuple[int, tuple[int, int] | None]:
    """Validates the PCD header and that the data section is as long as it declares;
    returns the declared point count and, for an organised cloud (HEIGHT > 1, WIDTH x HEIGHT
    points), its (height, width)."""
    header: dict[str, list[str]] = {}
    pos = 0
    while True:
        newline = data.find(b"\n", pos)
        line_end = len(data) if newline < 0 else newline
        line = data[pos:line_end].decode("ascii", errors="replace").strip()
        pos = line_end + 1
        if line and not line.startswith("#"):
            key, *values = line.split()
            header[key.upper()] = values
            if key.upper() == "DATA":
                break
        if newline < 0:
            raise _fail(path, "PCD header has no DATA line; corrupt, truncated or not a PCD file")
    try:
        fields = header["FIELDS"]
        sizes = [int(v) for v in header["SIZE"]]
        counts = [int(v) for v in header.get("COUNT", ["1"] * len(fields))]
        width = int(header["WIDTH"][0]) if "WIDTH" in header else None
        height = int(header["HEIGHT"][0]) if "HEIGHT" in header else None
        if "POINTS" in header:
            n_points = int(header["POINTS"][0])
        else:
            n_points = int(header["WIDTH"][0]) * int(header["HEIGHT"][0])
        kind = header["DATA"][0].lower()
    except (KeyError, IndexError, ValueError) as err:
        raise _fail(path, f"malformed PCD header ({err!r})") from err
    if not (len(fields) == len(sizes) == len(counts)):
        raise _fail(path, "malformed PCD header: FIELDS, SIZE and COUNT differ in length")
    if not {"x", "y", "z"} <= set(fields):
        raise _fail(path, f"PCD has no x, y, z fields (fields: {fields})")
    point_bytes = sum(s * c for s, c in zip(sizes, counts))
    body = data[pos:] if pos <= len(data) else b""
    if kind == "ascii":
        rows = sum(1 for ln in body.splitlines() if ln.strip())
        if rows < n_points:
            raise _fail(path, f"truncated: header declares {n_points} points, file has {rows} rows")
    elif kind == "binary":
        if len(body) < n_points * point_bytes:
            raise _fail(
                path,
                f"truncated: header declares {n_points} points "
                f"({n_points * point_bytes} bytes), file holds {len(body)} bytes",
            )
    elif kind == "binary_compressed":
        if len(body) < 8:
            raise _fail(path, "truncated: binary_compressed PCD without its size words")
        compressed, uncompressed = struct.unpack("<II", body[:8])
        if uncompressed != n_points * point_bytes:
            raise _fail(
                path,
                f"corrupt binary_compressed PCD: {uncompressed} uncompressed bytes "
                f"for {n_points} points of {point_bytes} bytes",
            )
        if len(body) - 8 < compressed:
            raise _fail(path, f"truncated: {compressed} compressed bytes declared, {len(body) - 8} present")
    else:
        raise _fail(path, f"unsupported PCD DATA kind {kind!r}")
    if width is not None and height is not None and height > 1 and width * height == n_points > 0:
        return n_points, (height, width)
    return n_points, None


def _read_pcd(path: Path):
    from vger_jax._env import import_open3d

    n_points, grid = _check_pcd(path, path.read_bytes())
    o3d = import_open3d()
    # We raise our own error below; open3d's console warnings would only duplicate it.
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        pcd = o3d.t.io.read_point_cloud(str(path), remove_nan_points=False, remove_infinite_points=False)  # pyright: ignore[reportArgumentType]  (open3d's stubs say PathLike; it takes str)
    keys = set(pcd.point)
    got = len(pcd.point["positions"]) if "positions" in keys else 0
    if got != n_points:
        raise _fail(
            path,
            f"corrupt or unsupported PCD: header declares {n_points} points, open3d read {got}",
        )
    points = pcd.point["positions"].numpy()
    colors = _colors_from_channels(pcd.point["colors"].numpy()) if "colors" in keys else None
    conf_name = _pick_confidence(sorted(keys))
    confidence = None if conf_name is None else pcd.point[conf_name].numpy().reshape(-1)
    return points, colors, confidence, grid


def _organise_pcd_header(data: bytes, n: int, grid: tuple[int, int]) -> bytes:
    """open3d writes every cloud as WIDTH N, HEIGHT 1: the header of an organised one instead."""
    end = data.find(b"\nDATA ")
    head, body = data[:end], data[end:]
    new_head = head.replace(f"\nWIDTH {n}\n".encode(), f"\nWIDTH {grid[1]}\n".encode(), 1)
    new_head = new_head.replace(b"\nHEIGHT 1\n", f"\nHEIGHT {grid[0]}\n".encode(), 1)
    if end < 0 or new_head.count(b"\nWIDTH ") != 1 or f"\nHEIGHT {grid[0]}\n".encode() not in new_head:
        raise CloudError("open3d's PCD header is not as expected (WIDTH N, HEIGHT 1); cannot mark it organised")
    return new_head + body


def _write_pcd(path: Path, cloud: PointCloud, ascii: bool, compressed: bool) -> None:
    from vger_jax._env import import_open3d

    o3d = import_open3d()
    pcd = o3d.t.geometry.PointCloud(o3d.core.Tensor(np.ascontiguousarray(cloud.points)))  # pyright: ignore[reportCallIssue]  (open3d's stubs omit Tensor(ndarray))
    if cloud.colors is not None:
        pcd.point["colors"] = o3d.core.Tensor(np.ascontiguousarray(cloud.colors))  # pyright: ignore[reportCallIssue]  (open3d's stubs omit Tensor(ndarray))
    if cloud.confidence is not None:
        pcd.point["confidence"] = o3d.core.Tensor(np.ascontiguousarray(cloud.confidence[:, None]))  # pyright: ignore[reportCallIssue]  (open3d's stubs omit Tensor(ndarray))
    # open3d writes in place; write a sibling with the right extension, then rename over.
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".pcd", dir=path.parent)
    os.close(fd)
    try:
        ok = o3d.t.io.write_point_cloud(tmp, pcd, write_ascii=ascii, compressed=compressed and not ascii)  # pyright: ignore[reportArgumentType]  (open3d's stubs say PathLike; it takes str)
        if not ok:
            raise CloudError(f"cannot write point cloud '{path}': open3d's PCD writer failed")
        if cloud.grid is not None and cloud.n_images == 1:
            data = Path(tmp).read_bytes()
            Path(tmp).write_bytes(_organise_pcd_header(data, len(cloud), cloud.grid))
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


# ------------------------------------------------------------------------------ XYZ and NPZ


def _read_xyz(path: Path):
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "input contained no data": reported below instead
            table = np.loadtxt(path, dtype=np.float64, comments="#", usecols=(0, 1, 2), ndmin=2)
    except (ValueError, IndexError) as err:
        raise _fail(path, f"corrupt text cloud, expected 3+ numeric columns per line ({err})") from err
    return table.reshape(-1, 3), None, None, None


def _read_npz(path: Path):
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as err:
        raise _fail(path, f"corrupt or unsupported NPZ ({err})") from err
    if "points" not in arrays:
        raise _fail(path, f"NPZ has no 'points' array (arrays: {sorted(arrays)})")
    points, grid = arrays["points"], None
    if points.ndim in (3, 4) and points.shape[-1] == 3:  # (H, W, 3) or (V, H, W, 3): organised
        grid = (int(points.shape[-3]), int(points.shape[-2]))
        points = points.reshape(-1, 3)
    if "grid" in arrays:
        shape = np.asarray(arrays["grid"]).reshape(-1)
        if shape.shape != (2,) or not np.issubdtype(shape.dtype, np.integer):
            raise _fail(path, f"NPZ 'grid' must be two integers (height, width), got {arrays['grid']!r}")
        if grid is not None and tuple(int(v) for v in shape) != grid:
            raise _fail(path, f"NPZ 'grid' {shape.tolist()} disagrees with the points' shape {arrays['points'].shape}")
        grid = (int(shape[0]), int(shape[1]))
    colors, confidence = arrays.get("colors"), arrays.get("confidence")
    if grid is not None:  # per-pixel colours and confidence come as images too
        colors = None if colors is None else colors.reshape(-1, 3)
        confidence = None if confidence is None else confidence.reshape(-1)
    return points, colors, confidence, grid


_READERS = {
    ".ply": _read_ply, ".pcd": _read_pcd, ".xyz": _read_xyz, ".txt": _read_xyz, ".npz": _read_npz,
}  # fmt: skip


def load_cloud(path: str | os.PathLike, *, confidence=None) -> PointCloud:
    """Reads a point cloud, choosing the reader by the file's extension.

    Args:
      path: a ``.ply``, ``.pcd``, ``.xyz``/``.txt`` or ``.npz`` file (see the module docstring).
      confidence: optional (N,) per-point confidence, e.g. a 3D model's per-pixel confidence
        for an organised cloud; it replaces any confidence stored in the file.

    Returns:
      The cloud, with ``source`` set to ``path``. Non-finite points are kept (see
      ``drop_nonfinite``); a file whose points are all non-finite is an error.

    Raises:
      CloudError: missing file, unknown extension, empty, corrupt or truncated file, no points,
        only non-finite points, or a ``confidence`` of the wrong length.
    """
    path = Path(path)
    if not path.exists():
        raise _fail(path, "no such file")
    if path.is_dir():
        raise _fail(path, "is a directory")
    ext = path.suffix.lower()
    if ext not in _READERS:
        supported = ", ".join(READ_EXTENSIONS)
        raise _fail(path, f"unknown extension {path.suffix!r} (supported: {supported})")
    if path.stat().st_size == 0:
        raise _fail(path, "empty file (0 bytes)")
    points, colors, file_confidence, grid = _READERS[ext](path)
    n = len(points)
    if confidence is not None:
        confidence = np.asarray(confidence)
        if confidence.reshape(-1).shape != (n,):
            raise _fail(
                path, f"confidence has {confidence.size} values (shape {confidence.shape}) but the cloud has {n} points"
            )
        file_confidence = confidence.reshape(-1)
    cloud = PointCloud(points=points, colors=colors, confidence=file_confidence, source=str(path), grid=grid)
    if n == 0:
        raise _fail(path, "the file holds no points")
    if not np.isfinite(cloud.points).all(axis=1).any():
        raise _fail(path, f"all {n} points are non-finite (NaN or inf)")
    return cloud


def save_cloud(
    path: str | os.PathLike,
    cloud: PointCloud,
    *,
    ascii: bool = False,
    compressed: bool = True,
    comments: tuple[str, ...] = (),
) -> Path:
    """Writes ``cloud`` atomically, choosing the format by the extension; returns the path.

    Args:
      path: ``.ply`` (float32 x y z, uchar red green blue, float confidence: each when present),
        ``.pcd`` (via open3d; colours and confidence kept), ``.xyz``/``.txt`` (positions only),
        ``.npz`` (every array, exactly).
      ascii: text instead of binary, for PLY and PCD.
      compressed: for binary PCD, ``binary_compressed`` (LZF) instead of ``binary``.
      comments: PLY header comment lines (PLY only).
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in WRITE_EXTENSIONS:
        raise CloudError(
            f"cannot write point cloud '{path}': unknown extension {path.suffix!r} "
            f"(supported: {', '.join(WRITE_EXTENSIONS)})"
        )
    if len(cloud) == 0:
        raise CloudError(f"cannot write point cloud '{path}': the cloud is empty")
    if comments and ext != ".ply":
        raise CloudError(f"cannot write point cloud '{path}': header comments are PLY-only")
    if any("\n" in c or "\r" in c for c in comments):
        raise CloudError(f"cannot write point cloud '{path}': a PLY comment must be one line")
    path.parent.mkdir(parents=True, exist_ok=True)
    if ext == ".ply":
        return atomic_write_bytes(path, _ply_bytes(cloud, ascii, comments))
    if ext == ".pcd":
        _write_pcd(path, cloud, ascii, compressed)
        return path
    if ext in (".xyz", ".txt"):
        buf = _io.StringIO()
        np.savetxt(buf, cloud.points, fmt="%.9g")
        return atomic_write_bytes(path, buf.getvalue().encode("ascii"))
    arrays = {"points": cloud.points}
    if cloud.grid is not None:
        arrays["grid"] = np.asarray(cloud.grid, np.int64)
    if cloud.colors is not None:
        arrays["colors"] = cloud.colors
    if cloud.confidence is not None:
        arrays["confidence"] = cloud.confidence
    return atomic_save_npz(path, **arrays)
