"""Two small real stage types that prove the engine in its tests: ``make_rows`` writes N rows of the
``rows`` table, ``transform_rows`` scales them. :func:`register` adds them and the table to
curator's registries (tests/conftest.py calls it; ``python -m support.curator_cli`` too)."""

from __future__ import annotations

import math
import time

import numpy as np
import pyarrow as pa
from pydantic import Field

from curator.pipeline import StageContext, StageParams, stage
from curator.store.schemas import register_table, table_schema

ROWS = table_schema(
    "rows",
    1,
    "Generic test table of the engine's example stages.",
    [
        pa.field("index", pa.int64(), nullable=False),
        pa.field("value", pa.float64(), nullable=False),
        pa.field("text", pa.string(), nullable=False),
    ],
)


class MakeRowsParams(StageParams):
    rows: int = Field(100, ge=0, description="Number of rows to write.")
    units: int = Field(4, ge=1, description="Units of work (each committed separately; a killed run resumes from them).")
    sleep_s: float = Field(0.0, ge=0, description="Pause per unit (tests use it to kill a stage mid-way).")
    fail_at_unit: int | None = Field(None, description="Raise an error when reaching this unit (tests of failures).")


def make_rows(ctx: StageContext, params: MakeRowsParams) -> dict:
    """Example stage: write `rows` seeded random rows split over `units` resumable units."""
    per_unit = math.ceil(params.rows / params.units) if params.rows else 0
    units = [f"unit-{i:03d}" for i in range(params.units)]
    for unit in ctx.pending_units(units, label="units"):
        i = units.index(unit)
        if params.fail_at_unit is not None and i == params.fail_at_unit:
            raise RuntimeError(f"make_rows was told to fail at unit {i}")
        rng = np.random.default_rng(ctx.unit_seed(unit))
        lo, hi = i * per_unit, min(params.rows, (i + 1) * per_unit)
        rows = [{"index": j, "value": float(rng.normal()), "text": f"row {j}"} for j in range(lo, hi)]
        if params.sleep_s:
            time.sleep(params.sleep_s)
        with ctx.unit(unit) as out:
            out.write("rows", rows)
    return {"rows": params.rows}


class TransformRowsParams(StageParams):
    scale: float = Field(2.0, description="Multiply each value by this.")
    offset: float = Field(0.0, description="Then add this.")


def transform_batch(batch, scale: float, offset: float):
    """Per-batch pure function (rows in -> rows out), runnable by a distributed engine too."""
    import pyarrow.compute as pc

    values = pc.add(pc.multiply(batch.column("value"), scale), offset)
    return pa.record_batch([batch.column("index"), values, batch.column("text")], names=["index", "value", "text"])


def transform_rows(ctx: StageContext, params: TransformRowsParams) -> dict:
    """Example stage: value * scale + offset for every row of the input `rows` table."""
    n = 0
    for unit in ctx.pending_units(["all"], label="tables"):
        with ctx.unit(unit) as out:
            for batch in ctx.input_table("rows").iter_batches():
                out.write("rows", transform_batch(batch, params.scale, params.offset))
                n += batch.num_rows
    return {"rows": n}


def register() -> None:
    """Add the ``rows`` table and the two stage types to curator's registries (idempotent)."""
    register_table(ROWS)
    stage("make_rows", params=MakeRowsParams, outputs=("rows",), version="1")(make_rows)
    stage("transform_rows", params=TransformRowsParams, outputs=("rows",), version="1", needs=("rows",))(transform_rows)
