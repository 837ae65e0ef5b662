"""Stage manifests, cache keys and the workdir lock file.

``<workdir>/<stage>/manifest.json`` is written last (atomically), so its presence means the
stage finished. ``_progress.jsonl`` beside it records finished units while a stage runs, so a
killed stage resumes from them. ``<workdir>/curator.lock`` lists each completed stage's key.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from curator import __version__
from curator.pipeline.config import Pipeline, Stage
from curator.store.schemas import get_table
from curator.store.tables import atomic_write_bytes

MANIFEST = "manifest.json"
PROGRESS = "_progress.jsonl"
STATE = "_state.json"
LOCK = "curator.lock"
MANIFEST_FORMAT = 1


def file_fingerprint(paths: Any) -> str:
    """Size and modification time of each existing file (or every file under a folder)."""
    from pathlib import Path as _P

    parts = []
    for p in sorted(str(x) for x in paths):
        path = _P(p)
        files = sorted(f for f in path.rglob("*") if f.is_file()) if path.is_dir() else [path]
        for f in files:
            if f.exists():
                st = f.stat()
                parts.append(f"{f}:{st.st_size}:{st.st_mtime_ns}")
            else:
                parts.append(f"{f}:missing")
    return hashlib.sha256("|".join(parts).encode()).hexdigest()[:16]


def canonical_json(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)


def stage_params_json(stage: Stage) -> dict[str, Any]:
    return stage.params.model_dump(mode="json")


def keyed_params_json(stage: Stage) -> dict[str, Any]:
    """Params that shape outputs: fields declared with ``json_schema_extra={"cache": False}``
    (e.g. ``rerun_live``, which only adds a side recording) are left out of the cache key.

    Fields declared with ``{"cache": "when_set"}`` enter it only away from their default: an
    option added later, whose default is the old behaviour, keeps existing caches valid.
    """
    params = stage_params_json(stage)
    for name, f in type(stage.params).model_fields.items():
        extra = f.json_schema_extra if isinstance(f.json_schema_extra, dict) else {}
        if extra.get("cache") is False:
            params.pop(name, None)
        elif extra.get("cache") == "when_set" and getattr(stage.params, name) == f.default:
            params.pop(name, None)
    return params


def cache_key(stage: Stage, input_keys: dict[str, str], pipeline: Pipeline) -> str:
    """Hash of what determines a stage's outputs: type, code version, canonical params, input
    stages' keys, table schema versions, the seed and the settings that shape data.

    The device is left out on purpose: moving a run from CPU to GPU keeps its cache.
    """
    settings = pipeline.settings.model_dump(mode="json")
    settings.pop("device", None)  # hardware choices: same results up to rounding
    settings.pop("precision", None)
    payload = {
        "type": stage.type.name,
        "code_version": stage.type.version,
        "params": keyed_params_json(stage),
        "inputs": dict(sorted(input_keys.items())),
        "schemas": {t: get_table(t).version for t in stage.type.outputs},
        "seed": stage.seed(pipeline.seed),
        "settings": settings,
    }
    if stage.type.fingerprint is not None:
        payload["external"] = stage.type.fingerprint(stage.params)
    return hashlib.sha256(canonical_json(payload).encode()).hexdigest()[:16]


@dataclass
class Manifest:
    stage: str
    type: str
    params: dict[str, Any]
    cache_key: str
    input_keys: dict[str, str]
    code_version: str
    curator_version: str
    schema_versions: dict[str, int]
    tables: dict[str, dict[str, Any]]  # table -> {"rows": n, "shards": [ShardInfo...]}
    files: list[str]
    summary: dict[str, Any]
    started_at: str
    finished_at: str
    seconds: float
    format: int = MANIFEST_FORMAT
    extra: dict[str, Any] = field(default_factory=dict)

    def rows(self, table: str) -> int:
        return int(self.tables.get(table, {}).get("rows", 0))

    def shard_files(self, table: str) -> list[str]:
        return [s["file"] for s in self.tables.get(table, {}).get("shards", [])]

    def total_bytes(self) -> int:
        return sum(s["bytes"] for t in self.tables.values() for s in t.get("shards", []))


def read_manifest(stage_dir: Path) -> Manifest | None:
    path = stage_dir / MANIFEST
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
        return Manifest(**data)
    except (json.JSONDecodeError, TypeError):
        return None


def write_manifest(stage_dir: Path, manifest: Manifest) -> None:
    atomic_write_bytes(stage_dir / MANIFEST, json.dumps(asdict(manifest), indent=2, default=str).encode())


def outputs_complete(stage_dir: Path, manifest: Manifest) -> str | None:
    """None when every listed shard and file exists with its recorded size, else what is missing."""
    for table, info in manifest.tables.items():
        for s in info.get("shards", []):
            p = stage_dir / s["file"]
            if not p.exists():
                return f"shard {s['file']} is missing"
            if p.stat().st_size != s["bytes"]:
                return f"shard {s['file']} changed size"
    for f in manifest.files:
        if not (stage_dir / f).exists():
            return f"file {f} is missing"
    return None


def read_lock(workdir: Path) -> dict[str, str]:
    path = workdir / LOCK
    if not path.exists():
        return {}
    out = {}
    for line in path.read_text().splitlines():
        parts = line.split()
        if len(parts) == 2:
            out[parts[0]] = parts[1]
    return out


def write_lock(workdir: Path, keys: dict[str, str]) -> None:
    text = "".join(f"{name} {key}\n" for name, key in keys.items())
    atomic_write_bytes(workdir / LOCK, text.encode())


__all__ = [
    "Manifest",
    "cache_key",
    "read_manifest",
    "write_manifest",
    "outputs_complete",
    "read_lock",
    "write_lock",
    "__version__",
]
