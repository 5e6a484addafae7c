"""Atomic file and directory writes (a reader sees the old file or the new one, never half), and
the run-folder lock (one process writes a run folder at a time)."""

from __future__ import annotations

import contextlib
import errno
import fcntl
import io
import json
import os
import shutil
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from vger_jax.layout import LOCK_FILE


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# mkstemp creates files readable by the owner only; a result file gets the usual mode instead.
_FILE_MODE = 0o666 & ~_umask()


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Writes ``data`` to ``path`` through a temporary file in the same folder and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, _FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def _json_default(obj: Any):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "__array__"):
        return np.asarray(obj).tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def to_json(obj: Any) -> str:
    return json.dumps(obj, indent=2, default=_json_default, allow_nan=True) + "\n"


def atomic_write_json(path: str | os.PathLike, obj: Any) -> Path:
    return atomic_write_text(path, to_json(obj))


def atomic_save_npz(path: str | os.PathLike, **arrays: np.ndarray) -> Path:
    """``np.savez_compressed`` through a temporary file and a rename."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)  # pyright: ignore[reportArgumentType]  (numpy's stub types **arrays as its keyword options)
    return atomic_write_bytes(path, buf.getvalue())


@contextlib.contextmanager
def atomic_output_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yields a temporary path beside ``path`` with the same suffix, for writers that need a
    file name (an encoder that picks its format by extension, say); on success it replaces
    ``path`` in one rename, on an exception it is removed and ``path`` is left as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".tmp" + path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, _FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def atomic_directory(path: str | os.PathLike) -> Iterator[Path]:
    """Yields a temporary sibling folder; on success it replaces ``path`` in one rename.

    On an exception the temporary folder is removed and ``path`` is left as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    os.chmod(tmp, 0o777 & ~_umask())
    try:
        yield tmp
        old = None
        if path.exists():
            old = path.with_name(f".{path.name}.old-{os.getpid()}")
            os.replace(path, old)
        os.replace(tmp, path)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def png_bytes(rgb: np.ndarray) -> bytes:
    """PNG bytes of an (H, W, 3) uint8 RGB image."""
    from PIL import Image  # Pillow: only where images are written

    buf = io.BytesIO()
    Image.fromarray(np.asarray(rgb, np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def read_png(path: str | os.PathLike) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an image file (converted to RGB when it is not)."""
    from PIL import Image

    with Image.open(path) as img:
        return np.array(img.convert("RGB"), np.uint8)


# ---------------------------------------------------------------------------- one process per run folder


class RunFolderBusy(FileExistsError):
    """Another live process holds the run folder's lock (the CLI exits 2 on it)."""

    def __init__(self, folder: Path, holder: str):
        self.folder, self.holder = Path(folder), holder
        super().__init__(
            f"{folder} is in use by {holder}; wait for it to finish (or stop it) and run again, "
            "or choose another output folder"
        )


def _holder(path: Path) -> str:
    """Who holds the lock at ``path``, as written into it (the write may not have happened yet)."""
    try:
        text = path.read_text().strip()
    except OSError:
        text = ""
    lines = dict(line.split("=", 1) for line in text.splitlines() if "=" in line)
    if "pid" not in lines:
        return "another process (it has not written its pid yet)"
    command = f" ({lines['command']})" if lines.get("command") else ""
    return f"process {lines['pid']}{command}"


def _command_line() -> str:
    return " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]) if sys.argv and sys.argv[0] else "python"


def holds_files(folder: str | os.PathLike) -> bool:
    """Whether ``folder`` holds anything besides the run-folder lock file."""
    folder = Path(folder)
    return folder.is_dir() and any(entry.name != LOCK_FILE for entry in folder.iterdir())


@contextlib.contextmanager
def run_folder_lock(folder: str | os.PathLike, command: str | None = None) -> Iterator[Path]:
    """Holds an exclusive lock on the run folder ``folder`` for the ``with`` block.

    The lock is ``fcntl.flock`` on ``folder / LOCK_FILE`` (the folder is created when needed);
    the holder's pid and ``command`` (default: this process's command line) are written into
    it. A second process, or a second lock in this one, fails at once with ``RunFolderBusy``
    naming the folder and the holder's pid. The kernel releases the lock when its process
    dies, so a lock file left by a killed process does not block the next run. The lock file
    is removed when the block ends, and so is the folder when this call created it and
    nothing was written into it.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise FileExistsError(f"{folder} exists and is not a folder")
    created = not folder.exists()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOCK_FILE
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, _FILE_MODE)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            os.close(fd)
            if err.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                raise RunFolderBusy(folder, _holder(path)) from None
            raise
        # The holder removes the file when it lets go: if that happened between our open and our
        # lock, we hold a lock on a file nobody else sees, and start again.
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
        created = created or not folder.exists()
        folder.mkdir(parents=True, exist_ok=True)
    try:
        os.ftruncate(fd, 0)
        os.write(fd, f"pid={os.getpid()}\ncommand={command or _command_line()}\n".encode())
        yield folder
    finally:
        # Removed while still locked; a process that opened it meanwhile finds, once it gets the
        # lock, that the path is no longer its file (the check above), and starts again.
        with contextlib.suppress(OSError):
            path.unlink()
        if created:
            with contextlib.suppress(OSError):
                folder.rmdir()  # only when empty
        os.close(fd)  # closing the last descriptor releases the flock
