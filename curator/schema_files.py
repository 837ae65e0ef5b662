"""Generated files in schemas/: the pipeline file JSON Schema and one file per Arrow table.

The Python definitions (curator.pipeline.config, curator.store.schemas) are the source of truth;
a test fails when the files in schemas/ are stale (`curator schemas --write` regenerates them).
"""

from __future__ import annotations

import json
from pathlib import Path

from curator.store.schemas import BUILTIN_TABLES, TableSchema

SCHEMA_DIR = Path(__file__).resolve().parent.parent / "schemas"


def table_schema_json(table: TableSchema) -> dict:
    """One table's file; a class-distribution field is shown at the paper's C + 1 = 7 and says that
    its length follows the run's categories (settings.categories: C + 1 entries, background first)."""
    out = {
        "table": table.name,
        "version": table.version,
        "doc": table.doc,
        "fields": [{"name": f.name, "type": str(f.type), "nullable": f.nullable} for f in table.schema],
    }
    for f in out["fields"]:
        if f["name"] in table.class_fields:
            f["length"] = "C + 1: the run's categories (settings.categories) plus background; 7 for the paper's six"
    return out


def expected_files() -> dict[str, str]:
    from curator.pipeline.config import pipeline_json_schema

    files = {"pipeline.schema.json": json.dumps(pipeline_json_schema(), indent=2, sort_keys=True) + "\n"}
    for table in sorted(BUILTIN_TABLES, key=lambda t: t.name):
        files[f"{table.name}.schema.json"] = json.dumps(table_schema_json(table), indent=2) + "\n"
    return files


def write_schema_files(directory: Path = SCHEMA_DIR) -> list[Path]:
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for name, text in expected_files().items():
        p = directory / name
        p.write_text(text)
        written.append(p)
    return written


def check_schema_files(directory: Path = SCHEMA_DIR) -> list[str]:
    """Names of files that are missing or differ from what the code generates."""
    stale = []
    for name, text in expected_files().items():
        p = directory / name
        if not p.exists() or p.read_text() != text:
            stale.append(name)
    return stale
