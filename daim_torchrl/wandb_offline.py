"""Reading W&B offline run files (``.wandb``) back without network or account: history, config and summary."""

from __future__ import annotations

import json
import re
import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

_BLOCK = 32768
_HEADER = 7  # file header "<4sHB" (ident, magic, version) and record header "<IHB" (crc, length, type)
_FULL, _FIRST, _MIDDLE, _LAST = 1, 2, 3, 4


def _wandb_records(path: Path) -> Iterator[Any]:
    """The protobuf ``Record``s of one ``.wandb`` transaction log.

    The file is a leveldb-style log (https://github.com/google/leveldb/blob/main/doc/log_format.md): a 7-byte
    header (":W&B", magic 0xBEE1, version 0) then 32 KiB blocks of records (crc32, length, type, data), a record
    split over blocks as FIRST/MIDDLE/LAST. Older wandb releases shipped this reader as
    ``wandb/sdk/internal/datastore.py``; 0.31 writes the same format from its Go core and has no Python
    reader, so this is a small port of it using wandb's own protobuf classes.
    """
    from wandb.proto import wandb_internal_pb2

    data = path.read_bytes()
    ident, magic, version = struct.unpack("<4sHB", data[:_HEADER])
    if ident != b":W&B" or magic != 0xBEE1 or version != 0:
        raise ValueError(f"{path}: not a W&B transaction log")
    pos, parts = _HEADER, []
    while pos + _HEADER <= len(data):
        left = _BLOCK - pos % _BLOCK
        if left < _HEADER:  # block trailer: zero padding
            pos += left
            continue
        _crc, length, kind = struct.unpack("<IHB", data[pos : pos + _HEADER])
        if kind == 0 and length == 0:  # zero padding to the block's end
            pos += left
            continue
        chunk = data[pos + _HEADER : pos + _HEADER + length]
        if len(chunk) < length:  # a record cut by a kill: stop there
            return
        pos += _HEADER + length
        parts = [chunk] if kind in (_FULL, _FIRST) else [*parts, chunk]
        if kind in (_FULL, _LAST):
            record = wandb_internal_pb2.Record()
            record.ParseFromString(b"".join(parts))
            yield record


def _set_nested(target: dict, keys: Sequence[str], value: Any) -> None:
    for key in keys[:-1]:
        target = target.setdefault(key, {})
    target[keys[-1]] = value


@dataclass
class WandbOfflineRun:
    """What :func:`read_wandb_offline_run` found in a run's offline W&B files."""

    config: dict
    """The W&B config (latest value of each key, W&B's own ``_wandb`` entry left out)."""
    history: list[dict]
    """History rows in ``_step`` order; media items are dicts (``{"_type": "image-file", "path": ...}``)."""
    run_id: str | None = None
    name: str | None = None
    project: str | None = None
    entity: str | None = None
    group: str | None = None
    tags: list[str] = field(default_factory=list)
    job_type: str | None = None
    images: list[str] = field(default_factory=list)
    """History keys that held a ``wandb.Image``."""
    videos: list[str] = field(default_factory=list)
    """History keys that held a ``wandb.Video``."""
    artifacts: list[tuple[str, str]] = field(default_factory=list)
    """(name, type) of every logged artifact."""
    files: list[Path] = field(default_factory=list)
    """The ``.wandb`` files read, in order."""


def _offline_run_files(run_dir: Path) -> list[Path]:
    """Every ``offline-run-<time>-<id>[-<n>]/run-<id>.wandb`` under ``run_dir/wandb``, oldest first."""
    found = []
    for path in (Path(run_dir) / "wandb").glob("offline-run-*/run-*.wandb"):
        run_id = path.stem[len("run-") :]
        m = re.fullmatch(rf"offline-run-(\d{{8}}_\d{{6}})-{re.escape(run_id)}(?:-(\d+))?", path.parent.name)
        if m:  # a second run started within the same second gets the suffix "-1", "-2", ...
            found.append(((m.group(1), int(m.group(2) or 0)), path))
    return [p for _, p in sorted(found)]


def read_wandb_offline_run(run_dir: Path) -> WandbOfflineRun:
    """Parse all offline W&B runs under ``run_dir/wandb`` (a run and its resumptions), no network.

    History rows of all files are merged in file order; a row whose ``_step`` is not above the last kept one
    is dropped, as W&B drops a step below the run's current step, so a row re-logged after a resume appears
    once (the first copy).
    """
    files = _offline_run_files(run_dir)
    if not files:
        raise FileNotFoundError(f"no offline W&B run under {Path(run_dir) / 'wandb'}")
    out = WandbOfflineRun(config={}, history=[], files=files)
    last_step = -1
    for path in files:
        for record in _wandb_records(path):
            which = record.WhichOneof("record_type")
            if which == "run":
                run = record.run
                out.run_id, out.name, out.project = run.run_id, run.display_name, run.project
                out.entity, out.group, out.job_type = run.entity or None, run.run_group or None, run.job_type or None
                out.tags = list(run.tags)
                _config_update(out.config, run.config.update)
            elif which == "config":
                _config_update(out.config, record.config.update)
            elif which == "artifact":
                out.artifacts.append((record.artifact.name, record.artifact.type))
            elif which == "history":
                row: dict = {}
                for item in record.history.item:
                    keys = list(item.nested_key) or [item.key]
                    _set_nested(row, keys, json.loads(item.value_json))
                step = row.get("_step", record.history.step.num)
                if step <= last_step:
                    continue
                last_step = step
                for key, value in row.items():
                    if isinstance(value, dict) and value.get("_type") == "image-file" and key not in out.images:
                        out.images.append(key)
                    if isinstance(value, dict) and value.get("_type") == "video-file" and key not in out.videos:
                        out.videos.append(key)
                out.history.append(row)
    out.config.pop("_wandb", None)
    return out


def _config_update(config: dict, items) -> None:
    for item in items:
        keys = list(item.nested_key) or [item.key]
        _set_nested(config, keys, json.loads(item.value_json))


def read_wandb_offline(run_dir: Path) -> tuple[dict, list[dict]]:
    """``(config, history)`` of the offline W&B run(s) under ``run_dir/wandb``; see :func:`read_wandb_offline_run`."""
    run = read_wandb_offline_run(run_dir)
    return run.config, run.history


__all__ = ["WandbOfflineRun", "read_wandb_offline", "read_wandb_offline_run"]
