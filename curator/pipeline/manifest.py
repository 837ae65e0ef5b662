"""Stage manifests, cache keys and the workdir lock file.

``<workdir>/<stage>/manifest.json`` is written last (atomically), so its presence means the
stage finished. ``_progress.jsonl`` beside it records finished units while a stage runs, so a
killed stage resumes from them. ``<workdir>/curator.lock`` lists each completed stage's key.

Lineage is by content: a manifest lists the SHA-256 of every file its stage wrote (each shard's
``sha256``, ``file_digests`` for the other files) and one ``output_digest`` over all of them; a
stage's cache key covers its inputs' output digests and the content of the outside files it
reads (``file_fingerprint``), so it changes exactly when what the stage reads changes.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from curator import __version__
from curator.pipeline.config import Pipeline, Stage
from curator.store.digests import file_digest
from curator.store.schemas import TableSchema, get_table
from curator.store.tables import atomic_write_bytes

MANIFEST = "manifest.json"
PROGRESS = "_progress.jsonl"
STATE = "_state.json"
LOCK = "curator.lock"
MANIFEST_FORMAT = 2  # 2: content digests of outputs, inputs' output digests, declared outputs


def file_fingerprint(paths: Any) -> str:
    """Content (SHA-256) of each existing file, or of every file under a folder, as one hash.

    Digests come from the current ``digest_cache`` (curator.store.digests), so an unchanged
    file is read once, not at every plan.
    """
    parts = []
    for p in sorted(str(x) for x in paths):
        path = Path(p)
        files = sorted(f for f in path.rglob("*") if f.is_file()) if path.is_dir() else [path]
        for f in files:
            parts.append(f"{f}:{file_digest(f)}" if f.is_file() else f"{f}:missing")
    return hashlib.sha256("|".join(parts).encode()).hexdigest()[:16]


def path_params_fingerprint(*names: str) -> Callable[[Any], str]:
    """A stage ``fingerprint`` hashing the content of the files named by params ``names``
    (each a path, a folder or None), e.g. ``path_params_fingerprint("checkpoint")``. The names go
    with it as ``path_params``: the stage registry takes them as the params validation checks exist."""

    def fingerprint(params: Any) -> str:
        paths = [v for n in names for v in _as_paths(getattr(params, n, None))]
        return file_fingerprint(paths) if paths else ""

    fingerprint.path_params = names  # type: ignore[attr-defined]
    return fingerprint


def _as_paths(value: Any) -> list[str]:
    if value is None:
        return []
    if isinstance(value, dict):
        return [str(v) for v in value.values()]
    return [str(value)]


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
        elif extra.get("cache") == "when_set" and getattr(stage.params, name) == f.get_default(call_default_factory=True):
            params.pop(name, None)
    return params


def external_fingerprint(stage: Stage, workdir: Path | None = None) -> str:
    """The content of files outside the workdir the stage reads ('' when there are none). A
    fingerprint marked ``reads_inputs`` also gets its input stages' folders in ``workdir``
    ({name: folder}): what a Label Studio pull reads is the tasks its push input recorded."""
    fingerprint = stage.type.fingerprint
    if fingerprint is None:
        return ""
    if getattr(fingerprint, "reads_inputs", False):
        return fingerprint(stage.params, {name: Path(workdir) / name for name in stage.inputs} if workdir is not None else {})
    return fingerprint(stage.params)


def cache_key(stage: Stage, input_digests: dict[str, str], pipeline: Pipeline, external: str | None = None) -> str:
    """Hash of what determines a stage's outputs: type, code version, canonical params, input
    stages' output digests, table schema versions, the seed, the settings that shape data and
    the content of outside files (``external``, computed here when not given).

    The device is left out on purpose: moving a run from CPU to GPU keeps its cache.
    """
    settings = pipeline.settings.model_dump(mode="json")
    settings.pop("device", None)  # hardware choices: same results up to rounding
    settings.pop("precision", None)
    settings.pop("executor", None)  # where units run: the same tables either way
    settings.pop("ray", None)
    payload = {
        "type": stage.type.name,
        "code_version": stage.type.version,
        "params": keyed_params_json(stage),
        "inputs": dict(sorted(input_digests.items())),
        "schemas": {t: get_table(t).version for t in stage.type.outputs},
        "seed": stage.seed(pipeline.seed),
        "settings": settings,
    }
    external = external_fingerprint(stage, pipeline.workdir) if external is None else external
    if external:
        payload["external"] = external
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
    input_digests: dict[str, str] = field(default_factory=dict)  # input stage -> its output digest
    file_digests: dict[str, str] = field(default_factory=dict)  # each of ``files`` -> SHA-256
    artifacts: dict[str, str] = field(default_factory=dict)  # declared output (model, policy) -> file
    external: str = ""  # content fingerprint of the outside files the stage read
    output_digest: str = ""  # one hash over every output file's digest
    commit: str = ""  # the checkout's commit that ran the stage (curator.provenance.code_commit; -dirty: uncommitted code)
    categories: list[str] | None = None  # settings.categories' names it ran with (None: before they were recorded, the paper's six)

    def rows(self, table: str) -> int:
        return int(self.tables.get(table, {}).get("rows", 0))

    def shard_files(self, table: str) -> list[str]:
        return [s["file"] for s in self.tables.get(table, {}).get("shards", [])]

    @property
    def classes(self) -> int:
        """C + 1 of the class distributions in its tables (the paper's six when unrecorded)."""
        from curator.categories import NUM_CLASSES_WITH_BG

        return NUM_CLASSES_WITH_BG if self.categories is None else len(self.categories) + 1

    def table_schema(self, table: str) -> TableSchema:
        """The schema of one of its tables, sized for the categories it ran with."""
        return get_table(table, self.classes)

    def total_bytes(self) -> int:
        return sum(s["bytes"] for t in self.tables.values() for s in t.get("shards", []))

    def digests(self) -> dict[str, str | None]:
        """Every output file (shards, then other files) -> its recorded SHA-256 (None if unrecorded)."""
        out: dict[str, str | None] = {s["file"]: s.get("sha256") for t in self.tables.values() for s in t.get("shards", [])}
        out.update({f: self.file_digests.get(f) for f in self.files})
        return out

    def outdated(self) -> str | None:
        """Why this manifest's format cannot be trusted by this curator (None when current)."""
        if self.format != MANIFEST_FORMAT:
            return f"manifest format {self.format}, this curator writes {MANIFEST_FORMAT} (content digests): stale, rerun"
        return None


def combined_digest(digests: dict[str, str]) -> str:
    """One SHA-256 over (relative path, digest) pairs: a stage's output digest."""
    return hashlib.sha256(canonical_json(dict(sorted(digests.items()))).encode()).hexdigest()


def read_manifest(stage_dir: Path) -> Manifest | None:
    """The stage folder's manifest; None when absent or unreadable. Unknown keys (a newer
    format) are dropped, so such a manifest reads as outdated rather than failing."""
    path = stage_dir / MANIFEST
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
        known = {f.name for f in fields(Manifest)}
        return Manifest(**{k: v for k, v in data.items() if k in known})
    except (json.JSONDecodeError, TypeError, AttributeError, OSError):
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


def changed_outputs(stage_dir: Path, manifest: Manifest, digest: Callable[[Path], str] = file_digest) -> list[str]:
    """Each output file on disk that no longer matches the manifest: 'FILE: missing / changed
    (sha256 a -> b) / no digest recorded'. ``digest`` reads a file's SHA-256 (cached by default)."""
    problems = []
    for rel, want in manifest.digests().items():
        path = stage_dir / rel
        if not path.is_file():
            problems.append(f"{path}: missing")
        elif want is None:
            problems.append(f"{path}: no digest recorded (rerun the stage)")
        elif (got := digest(path)) != want:
            problems.append(f"{path}: content changed (sha256 {want[:12]} in the manifest, {got[:12]} on disk)")
    return problems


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
    "changed_outputs",
    "combined_digest",
    "file_fingerprint",
    "read_manifest",
    "write_manifest",
    "outputs_complete",
    "read_lock",
    "write_lock",
    "__version__",
]
