"""Re-running a run from its ``manifest.json``: the settings it recorded, ready for the pipeline.

``manifest.json`` (written by the pipeline after every stage) records ``settings`` — the run's
``RunSettings.to_dict()`` — with the input image, the backends and the versions. JSON turns the
settings' tuples into lists; ``settings_from_manifest`` gives them back as the keyword arguments
the settings were made from (``goal`` a tuple; ``weights`` and ``udf_options`` the
{name: value} mappings ``RunSettings`` accepts), so ``RunSettings(**settings_from_manifest(m))``
is the same run. ``read_manifest`` checks the file and says what is wrong with it.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

MANIFEST_FILE = "manifest.json"
SUPPORTED_FORMATS = (
    1,
    2,
)  # the pipeline's FORMAT_VERSION (vger_jax.pipeline.cache); 2: the stage keys changed, the settings did not
# Settings recorded as JSON lists that the settings hold as tuples.
TUPLE_SETTINGS = ("goal",)
# Settings recorded as {name: value} objects (RunSettings keeps them as sorted pairs).
MAPPING_SETTINGS = ("weights", "udf_options")


class ManifestError(ValueError):
    """A manifest.json that is missing, unreadable or of an unknown format."""


def read_manifest(path: str | os.PathLike) -> dict:
    """The manifest of a run folder (or the file itself), checked: a JSON object with a known
    ``format_version`` and a ``settings`` object."""
    path = Path(path)
    if path.is_dir():
        path = path / MANIFEST_FILE
    if not path.is_file():
        raise ManifestError(f"{path}: no manifest (a run folder written by `vger run` or `vger demo` has one)")
    try:
        manifest = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ManifestError(f"{path}: corrupt JSON ({err})") from err
    _check(manifest, str(path))
    return manifest


def _check(manifest: Any, where: str) -> None:
    if not isinstance(manifest, Mapping):
        raise ManifestError(f"{where}: a manifest is a JSON object, got {type(manifest).__name__}")
    version = manifest.get("format_version")
    if version not in SUPPORTED_FORMATS:
        raise ManifestError(f"{where}: manifest format_version {version!r} is not one of {list(SUPPORTED_FORMATS)}")
    if not isinstance(manifest.get("settings"), Mapping):
        raise ManifestError(f"{where}: the manifest has no 'settings' object")


def settings_from_manifest(manifest: Mapping) -> dict:
    """{setting: value} of the run ``manifest`` recorded (the keyword arguments of its
    settings): lists back to tuples where the settings hold tuples, mappings kept as
    mappings, every other value as recorded. Raises ManifestError for a manifest without
    settings or of an unknown format."""
    _check(manifest, "manifest")
    settings = dict(manifest["settings"])
    for name in TUPLE_SETTINGS:
        if isinstance(settings.get(name), list):
            settings[name] = tuple(settings[name])
    for name in MAPPING_SETTINGS:
        value = settings.get(name)
        if value is None:
            continue
        if isinstance(value, list):  # recorded as pairs
            value = {k: v for k, v in value}
        if not isinstance(value, Mapping):
            raise ManifestError(f"manifest setting {name!r} must be an object, got {type(value).__name__}")
        settings[name] = dict(value)
    return settings


def image_from_manifest(manifest: Mapping) -> str | None:
    """The input image path the run recorded (None: a synthetic scene's rendered input view)."""
    _check(manifest, "manifest")
    return manifest.get("image")
