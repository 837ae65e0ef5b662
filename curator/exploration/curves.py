"""Training curves of the exploration policy: rows of the ``policy_curves`` table (declared in
curator.store.schemas) and their plot."""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa

from curator.exploration.rewards import TERMS
from curator.store.reports import new_figure, save_figure
from curator.store.schemas import POLICY_CURVE_FLOAT_COLUMNS, POLICY_CURVES


def curve_table(rows: list[dict[str, float]]) -> pa.Table:
    """Curve rows (from :func:`curator.exploration.train.train`) as a ``policy_curves`` table."""
    cols = {"update": pa.array([int(r["update"]) for r in rows], pa.int32()), "env_steps": pa.array([int(r["env_steps"]) for r in rows], pa.int64())}
    for c in POLICY_CURVE_FLOAT_COLUMNS:
        cols[c] = pa.array([float(r.get(c, float("nan"))) for r in rows], pa.float64())
    return pa.Table.from_pydict(cols, schema=POLICY_CURVES.schema)


def plot_curves(rows: list[dict[str, float]], path: Path, title: str = "") -> Path:
    """Four panels against environment steps: return, explored area, reward terms, PPO losses."""
    steps = [r["env_steps"] for r in rows]
    fig, axes = new_figure((18, 3.6), 1, 4)
    axes[0].plot(steps, [r["episode_return"] for r in rows], marker=".")
    axes[0].set_title("episode return (trained reward)")
    axes[1].plot(steps, [r["explored_m2"] for r in rows], marker=".", color="tab:green")
    axes[1].set_title("explored area at episode end (m²)")
    for k in TERMS:
        axes[2].plot(steps, [r[f"{k}_per_episode"] for r in rows], marker=".", label=k)
    axes[2].set_yscale("symlog")
    axes[2].set_title("reward terms per episode")
    axes[2].legend(fontsize=8)
    for k in ("pg_loss", "v_loss", "entropy"):
        axes[3].plot(steps, [r.get(k, float("nan")) for r in rows], marker=".", label=k)
    axes[3].set_title("PPO")
    axes[3].legend(fontsize=8)
    for ax in axes:
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    path = Path(path)
    save_figure(fig, path, dpi=80)
    return path
