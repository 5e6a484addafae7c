"""Stage caching in a run folder: keys, records, and the ``previous/`` stash.

A stage's *key* is the SHA-256 of its own settings and its parents' keys (the input stage
hashes the image's pixels), so a key changes exactly when something the stage depends on
changes. A stage whose key matches its record in ``.stages/<stage>.json`` is skipped. A stage
that was interrupted has no record and runs again (``.stages/<stage>.pending`` says which key it
was running, so a resumable stage resumes only the same attempt). When settings change, the
previous output of a stage is not deleted: it moves to ``previous/<stage>-<key16>/`` and comes
back (without recomputation) if those settings return.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import time
from pathlib import Path
from typing import Any

from vger_jax.layout import (
    LOCK_FILE,
    MANIFEST_FILE,
    PREVIOUS_DIR,
    RECORD_FILE,
    RunFolder,
)
from vger_jax.pipeline.settings import PipelineError
from vger_jax.storage import atomic_write_json, to_json

# Bumped when a stage's files or the settings change meaning: every key changes with it.
FORMAT_VERSION = 2  # 2: settings nested (RunSettings.to_dict), every stage key changed with them


def stage_key(material: Any) -> str:
    """SHA-256 (hex) of ``material``'s canonical JSON."""
    return hashlib.sha256(to_json(material).encode()).hexdigest()


@dataclasses.dataclass
class StageOutcome:
    name: str
    key: str
    status: str  # "ran", "cached", "restored", "skipped"
    seconds: float
    info: dict


class RunDirectory:
    """The run folder: stage folders, their records (``.stages/``), and ``previous/``."""

    def __init__(self, root: str | os.PathLike):
        self.folder = RunFolder(root)
        self.root = self.folder.root
        if self.root.exists() and not self.root.is_dir():
            raise PipelineError(f"{self.root} exists and is not a folder")
        if self.root.is_dir() and not self.is_run(self.root):
            raise PipelineError(f"{self.root} already holds files that are not a vger run; choose a new or empty --out")
        self.records = self.folder.records

    @staticmethod
    def is_run(root: Path) -> bool:
        """True for an empty folder or one a pipeline run wrote (a lock file alone counts as empty)."""
        folder = RunFolder(root)
        entries = [p for p in root.iterdir() if p.name != LOCK_FILE]
        return not entries or folder.manifest.is_file() or folder.records.is_dir()

    def record(self, stage: str) -> dict | None:
        path = self.folder.record(stage)
        if not path.is_file():
            return None
        try:
            return json.loads(path.read_text())
        except json.JSONDecodeError:
            return None  # an unreadable record counts as absent: the stage runs again

    def write_record(self, stage: str, record: dict) -> None:
        atomic_write_json(self.folder.record(stage), record)

    def pending_key(self, stage: str) -> str | None:
        path = self.folder.pending(stage)
        return path.read_text() if path.is_file() else None

    def mark_pending(self, stage: str, key: str) -> None:
        self.records.mkdir(parents=True, exist_ok=True)
        self.folder.pending(stage).write_text(key)

    def clear_pending(self, stage: str) -> None:
        self.folder.pending(stage).unlink(missing_ok=True)

    def stash(self, stage: str, record: dict | None) -> None:
        """Moves the stage's folder (and record) out of the way into previous/<stage>-<key16>."""
        folder = self.folder.stage(stage)
        if record is None:
            if folder.exists():
                # An interrupted stage of some settings: keep its files, marked incomplete.
                target = self.root / PREVIOUS_DIR / f"{stage}-incomplete-{time.strftime('%Y%m%d-%H%M%S')}"
                target.parent.mkdir(parents=True, exist_ok=True)
                folder.rename(target)
            return
        if folder.exists():  # a record whose folder was deleted by hand has nothing to keep
            target = self.folder.previous_stage(stage, record["key"])
            target.parent.mkdir(parents=True, exist_ok=True)
            if target.exists():
                shutil.rmtree(target)
            folder.rename(target)
            atomic_write_json(target / RECORD_FILE, record)
        self.folder.record(stage).unlink(missing_ok=True)

    def restore(self, stage: str, key: str) -> dict | None:
        """Brings back previous/<stage>-<key16> when it holds a finished run with this key."""
        source = self.folder.previous_stage(stage, key)
        record_path = source / RECORD_FILE
        if not record_path.is_file():
            return None
        record = json.loads(record_path.read_text())
        if record.get("key") != key:
            return None
        record_path.unlink()
        source.rename(self.folder.stage(stage))
        self.write_record(stage, record)
        return record

    def previous_manifest(self) -> dict:
        path = self.root / MANIFEST_FILE
        return json.loads(path.read_text()) if path.is_file() else {}
