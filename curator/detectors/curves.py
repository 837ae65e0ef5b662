"""The loss curve of a detector's training as a PNG, for every family and both stages that train
(pretrain, finetune): the training loss per step, the held-out loss per epoch where there is one."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from curator.store.reports import new_figure, save_figure


def plot_loss_curve(rows: Iterable[Mapping[str, Any]], path: Path, title: str, best_epoch: int | None = None) -> None:
    """PNG of the training loss per step and the held-out loss per epoch (matplotlib, Agg); ``rows``
    are loss_curve rows (split, epoch, step, loss)."""
    rows = list(rows)
    fig, ax = new_figure((6, 3.5))
    train = [(r["step"], r["loss"]) for r in rows if r["split"] == "train"]
    hold = [(r["step"], r["loss"]) for r in rows if r["split"] == "holdout"]
    if train:
        ax.plot(*zip(*train), lw=0.8, label="train (per step)")
    if hold:
        ax.plot(*zip(*hold), "o-", ms=3, label="held out (per epoch)")
        if best_epoch is not None:
            best = [r for r in rows if r["split"] == "holdout" and r["epoch"] == best_epoch]
            if best:
                ax.axvline(best[0]["step"], color="grey", ls="--", lw=0.8, label=f"kept: epoch {best_epoch + 1}")
    ax.set(xlabel="step", ylabel="loss", title=title, yscale="log")
    ax.legend(fontsize=8)
    save_figure(fig, path, dpi=100)
