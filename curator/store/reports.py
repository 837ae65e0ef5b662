"""Writing a report's files: its stamp line, its figures (PNG, written atomically), its notes, a
copy of its files in a publish folder, and the comparison rule every curator report states.

The report stages (curator.stages.report, compare_exploration, label_efficiency,
audit_uncertainty) render their text and figures with their concept's functions and hand them
here to be written.
"""

from __future__ import annotations

import shutil
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from curator.provenance import code_commit, run_stamp
from curator.store.tables import atomic_path

DPI = 110
"""Resolution of every report figure."""


def stamp(cache_key: str, measured: Iterable[str]) -> tuple[str, str]:
    """(the commit rendering the report now, the report's stamp line): date, that commit (``-dirty``
    with uncommitted code), the rendering stage's config hash, CPU, and the commits of the runs it
    measured (``measured``: its input stages' manifest commits)."""
    commit = code_commit(mark_dirty=True)
    return commit, run_stamp(cache_key, commit, measured=list(measured))


def read_notes(path: str | Path | None, param: str = "run_notes") -> str | None:
    """The text of a hand-written note beside a report (None without one); a missing file is an error naming ``param``."""
    if path is None:
        return None
    if not Path(path).is_file():
        raise FileNotFoundError(f"{param}: no notes file at {str(path)!r} (a Markdown file whose text the report includes)")
    return Path(path).read_text()


def notes_section(text: str | None) -> str:
    """The ``## Notes`` section holding a hand-written note's text ('' without one)."""
    return "" if text is None else f"\n## Notes\n\n{text.strip()}\n"


def new_figure(figsize: tuple[float, float], nrows: int = 1, ncols: int = 1) -> tuple[Any, Any]:
    """A matplotlib figure and its axes (an array of them for several panels), drawn off screen (the Agg backend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(nrows, ncols, figsize=figsize)


def save_figure(fig: Any, path: str | Path, dpi: int = DPI) -> None:
    """Lay out, write as PNG (atomically: a reader never sees half a file) and close a matplotlib figure."""
    import matplotlib.pyplot as plt

    try:
        fig.tight_layout()
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=dpi, format="png")
    finally:
        plt.close(fig)


def publish(stage_dir: Path, names: Iterable[str], dest: str | Path) -> None:
    """Copy a report's files out of the stage folder (e.g. into benchmarks/results)."""
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    for name in names:
        shutil.copy2(Path(stage_dir) / name, dest / name)


def spread_verdict(mean_a: float, std_a: float, mean_b: float, std_b: float, seeds_a: int, seeds_b: int) -> str:
    """The comparison rule of every curator report: a difference counts when |Δ| > std_a + std_b.

    A row measured on one seed has no spread (its std is 0), so no difference to it can be judged.
    """
    if min(seeds_a, seeds_b) < 2:
        return "one seed: no spread to judge it by"
    return "larger than the spread" if abs(mean_a - mean_b) > std_a + std_b else "within the spread"
