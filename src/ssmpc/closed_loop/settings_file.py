"""Tuned controller settings on disk: a schema-versioned JSON file that travels with its model.

``ssmpc tune`` writes one, ``ssmpc track --settings FILE`` reads it. The file records what the
settings were tuned for (model file and its SHA-256, design, tuning reference and objective) and
the whole tuning table, so a run can be traced back::

    {"format": "ssmpc.tracking-settings", "schema_version": 1,
     "settings": {...}, "tuned_for": {...}, "tuning": {...}}
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ssmpc.closed_loop.settings import TrackingSettings
from ssmpc.io import write_json

__all__ = [
    "SETTINGS_FORMAT",
    "SETTINGS_SCHEMA_VERSION",
    "SettingsFileError",
    "file_sha256",
    "read_settings",
    "write_settings",
]

SETTINGS_FORMAT = "ssmpc.tracking-settings"
SETTINGS_SCHEMA_VERSION = 1


class SettingsFileError(ValueError):
    """A settings file that cannot be used; the message names the file and the field."""


def file_sha256(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a file's bytes (hex)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def write_settings(
    path: str | os.PathLike[str],
    settings: TrackingSettings,
    tuned_for: Mapping[str, Any] | None = None,
    tuning: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``settings`` (and where they come from) atomically as JSON; returns the path."""
    if not isinstance(settings, TrackingSettings):
        raise TypeError(f"`settings` must be a TrackingSettings; received {type(settings).__name__}")
    document = {
        "format": SETTINGS_FORMAT,
        "schema_version": SETTINGS_SCHEMA_VERSION,
        "settings": settings.to_dict(),
        "tuned_for": dict(tuned_for or {}),
        "tuning": dict(tuning or {}),
    }
    return write_json(path, document)


def read_settings(path: str | os.PathLike[str]) -> tuple[TrackingSettings, dict[str, Any]]:
    """Read a settings file: the validated settings and the file's ``tuned_for`` record."""
    path = Path(path)
    if not path.is_file():
        raise SettingsFileError(f"settings file not found: {path}")
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise SettingsFileError(f"{path}: not a JSON settings file ({error})") from error
    if not isinstance(document, dict):
        raise SettingsFileError(f"{path}: expected a JSON object; received {type(document).__name__}")
    if document.get("format") != SETTINGS_FORMAT:
        raise SettingsFileError(
            f"{path}: field `format` must be {SETTINGS_FORMAT!r}; received {document.get('format')!r}"
        )
    version = document.get("schema_version")
    if version != SETTINGS_SCHEMA_VERSION:
        raise SettingsFileError(
            f"{path}: field `schema_version` must be {SETTINGS_SCHEMA_VERSION} (this ssmpc reads that "
            f"version); received {version!r}"
        )
    values = document.get("settings")
    if not isinstance(values, dict):
        raise SettingsFileError(f"{path}: field `settings` must be an object; received {values!r}")
    tuned_for = document.get("tuned_for", {})
    if not isinstance(tuned_for, dict):
        raise SettingsFileError(f"{path}: field `tuned_for` must be an object; received {tuned_for!r}")
    try:
        settings = TrackingSettings.from_dict(values)
    except (TypeError, ValueError) as error:
        raise SettingsFileError(f"{path}: field `settings`: {error}") from error
    return settings, tuned_for
