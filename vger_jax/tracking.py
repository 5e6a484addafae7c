"""Run histories: ``history.csv`` written row by row, and optional TensorBoard scalars.

``HistoryWriter(path, columns)`` appends one row per step — ``step``, ``wall_time`` (Unix
seconds, as TensorBoard records it) and the named scalars — flushing each row, so a reader
(``tail -f``, a notebook) sees the run as it goes. ``close()`` rewrites the file in one
atomic rename with the rows sorted and checked, so a finished history is never half a file.

Resuming: ``HistoryWriter(path, columns, resume_from_step=S)`` keeps the complete rows with
step <= S (the steps a checkpoint holds), drops a torn last line and any row after S (steps
that will be run again), and appends from there; a row whose step is already recorded is
skipped, so a resumed fit never duplicates a step. A file with other columns is refused.

``tensorboard_writer(logdir)`` returns tensorboardX's ``SummaryWriter`` (an optional
dependency, ``pip install tensorboardX``); ``vger_jax.progress.ProgressBar(writer=...)`` sends
the scalars of a progress hook there. Ground layer: NumPy and the standard library only.
"""

from __future__ import annotations

import csv
import io
import math
import os
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np

from vger_jax.storage import atomic_write_text

HISTORY_FILE = "history.csv"
FIXED_COLUMNS = ("step", "wall_time")


class HistoryError(ValueError):
    """A history file that cannot be continued (other columns, unreadable rows)."""


def _format(value) -> str:
    if value is None:
        return ""
    v = float(value)
    if math.isnan(v):
        return "nan"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return repr(v)


def _parse_rows(path: Path, text: str, columns: Sequence[str]) -> list[list[str]]:
    """The complete rows of a history file's text (header checked; a torn last line dropped)."""
    lines = text.splitlines(keepends=True)
    if not lines:
        return []
    header = next(csv.reader([lines[0]]))
    if tuple(header) != tuple(columns):
        raise HistoryError(
            f"{path}: its columns {header} are not this run's {list(columns)}; "
            "write the history elsewhere or delete the file"
        )
    body = lines[1:]
    if body and not body[-1].endswith("\n"):
        body = body[:-1]  # an interrupted append
    rows = []
    for number, row in enumerate(csv.reader(body), start=2):
        if len(row) != len(columns):
            raise HistoryError(f"{path}, line {number}: {len(row)} fields, expected {len(columns)}")
        try:
            int(row[0])
            [float(v) for v in row[1:] if v != ""]
        except ValueError as err:
            raise HistoryError(f"{path}, line {number}: not a number ({err})") from err
        rows.append(row)
    return rows


class HistoryWriter:
    """``history.csv`` of one run (see the module docstring).

    path: the file (a folder means ``folder/history.csv``). columns: the scalar names, in
    order (``step`` and ``wall_time`` come first by themselves). resume_from_step: keep the
    rows up to this step (None: keep every complete row; 0: start a new history).
    """

    def __init__(self, path: str | os.PathLike, columns: Sequence[str], *, resume_from_step: int | None = None):
        path = Path(path)
        if path.is_dir():
            path = path / HISTORY_FILE
        self.path = path
        names = tuple(str(c) for c in columns)
        clash = [c for c in names if c in FIXED_COLUMNS]
        if clash or len(set(names)) != len(names):
            raise ValueError(f"history columns must be distinct and not {FIXED_COLUMNS}, got {list(names)}")
        self.scalars = names
        self.columns = FIXED_COLUMNS + names
        rows = _parse_rows(path, path.read_text(), self.columns) if path.is_file() else []
        if resume_from_step is not None:
            rows = [r for r in rows if int(r[0]) <= resume_from_step]
        rows.sort(key=lambda r: int(r[0]))
        self._steps = {int(r[0]) for r in rows}
        self.last_step = max(self._steps, default=None)
        # The kept rows, rewritten at once (atomically); then appends go to the same file.
        atomic_write_text(path, self._text(rows))
        self._file = open(path, "a", newline="")  # noqa: SIM115  (kept open for appends; close() closes it)
        self._writer = csv.writer(self._file)
        self.closed = False
        self._chunks_seen = 0

    def _text(self, rows: Iterable[Sequence[str]]) -> str:
        buf = io.StringIO()
        w = csv.writer(buf)
        w.writerow(self.columns)
        w.writerows(rows)
        return buf.getvalue()

    def append(
        self, step: int, scalars: Mapping[str, float] | None = None, *, wall_time: float | None = None, **named: float
    ) -> bool:
        """Adds the row of ``step`` (scalars by name; a missing one is left empty). Returns
        False (and writes nothing) when that step is already recorded."""
        if self.closed:
            raise ValueError(f"{self.path}: history already closed")
        values = {**(scalars or {}), **named}
        unknown = sorted(set(values) - set(self.scalars))
        if unknown:
            raise ValueError(f"{self.path}: unknown history columns {unknown}; the columns are {list(self.scalars)}")
        step = int(step)
        if step in self._steps:
            return False
        wall = time.time() if wall_time is None else float(wall_time)
        self._writer.writerow([str(step), repr(wall)] + [_format(values.get(c)) for c in self.scalars])
        self._file.flush()
        self._steps.add(step)
        self.last_step = step if self.last_step is None else max(self.last_step, step)
        return True

    def extend(self, steps: Sequence[int], values: np.ndarray, *, wall_time: float | None = None) -> int:
        """Adds one row per step: values (len(steps), len(columns)) in column order (a
        chunk's losses, say), all stamped with one wall time. Returns the rows written."""
        values = np.asarray(values, np.float64).reshape(len(steps), len(self.scalars))
        wall = time.time() if wall_time is None else wall_time
        return sum(self.append(int(s), dict(zip(self.scalars, row)), wall_time=wall) for s, row in zip(steps, values))

    def truncate_after(self, step: int) -> None:
        """Drops the rows after ``step`` (steps that will be run again), atomically."""
        self._file.close()
        rows = [r for r in _parse_rows(self.path, self.path.read_text(), self.columns) if int(r[0]) <= step]
        rows.sort(key=lambda r: int(r[0]))
        atomic_write_text(self.path, self._text(rows))
        self._steps = {int(r[0]) for r in rows}
        self.last_step = max(self._steps, default=None)
        self._file = open(self.path, "a", newline="")  # noqa: SIM115  (kept open for appends; close() closes it)
        self._writer = csv.writer(self._file)

    def on_chunk(self, step: int, losses: np.ndarray) -> None:
        """``fit_udf``'s ``on_chunk(step, losses (S, columns))``: the chunk's S rows, steps
        step − S + 1 .. step. The first chunk of a process tells where the fit (re)started:
        rows after its first step − 1 are dropped first, so a fit resumed from an older
        checkpoint than the history's last row appends without duplicating or skipping."""
        losses = np.asarray(losses)
        first = int(step) - len(losses) + 1
        if self._chunks_seen == 0:
            self.truncate_after(first - 1)
        self._chunks_seen += 1
        self.extend(range(first, int(step) + 1), losses)

    def __call__(self, done: int, total: int, scalars: Mapping[str, float] | None = None) -> None:
        """A progress_fn: each report with scalars becomes the row of step ``done``."""
        if scalars:
            self.append(done, {k: v for k, v in scalars.items() if k in self.scalars})

    def close(self) -> Path:
        """Ends the history: the file rewritten sorted by step in one atomic rename."""
        if self.closed:
            return self.path
        self._file.close()
        self.closed = True
        rows = _parse_rows(self.path, self.path.read_text(), self.columns)
        rows.sort(key=lambda r: int(r[0]))
        atomic_write_text(self.path, self._text(rows))
        return self.path

    def __enter__(self) -> HistoryWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_history(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """{column: (rows,) array} of a ``history.csv`` (``step`` int64, the rest float64, empty
    cells NaN). A torn last line is ignored."""
    path = Path(path)
    if path.is_dir():
        path = path / HISTORY_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no history file")
    text = path.read_text()
    header = next(csv.reader(text.splitlines()[:1]), None)
    if not header or tuple(header[:2]) != FIXED_COLUMNS:
        raise HistoryError(f"{path}: not a history file (its header is {header}, expected {list(FIXED_COLUMNS)} first)")
    rows = _parse_rows(path, text, header)
    out: dict[str, np.ndarray] = {"step": np.array([int(r[0]) for r in rows], np.int64)}
    for i, name in enumerate(header[1:], start=1):
        out[name] = np.array([float(r[i]) if r[i] != "" else np.nan for r in rows], np.float64)
    return out


def tensorboard_writer(logdir: str | os.PathLike):
    """tensorboardX's ``SummaryWriter(logdir)``: TensorBoard event files without TensorFlow.
    An optional dependency; the error says how to install it."""
    try:
        from tensorboardX import SummaryWriter
    except ImportError as err:
        raise ImportError("TensorBoard scalars need tensorboardX: pip install tensorboardX") from err
    return SummaryWriter(str(logdir))
