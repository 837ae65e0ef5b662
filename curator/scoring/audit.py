"""Where does the detector's uncertainty land? Each detection attributed to what it covers.

EITS rewards a policy for frames where some detected object has u > delta. That reward means
"go where the detector is confused about an object" only if the uncertain detections lie on
objects. When most of them are spurious blobs on walls and floors, high-u frames occur anywhere
and no policy can seek them. With ground truth (simulated frames carry instance ids), each
detection is attributed to the thing under the majority of its mask:

==================  ==============================================================
``target``          one of the six categories, and the detection's label is its class
``target_mislabel`` one of the six categories, under another label
``other_object``    furniture that is not a target (a bookshelf, a table: category 0)
``structure``       walls, floor, ceiling, doors (instance id 0)
==================  ==============================================================
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd

PLACES = ("target", "target_mislabel", "other_object", "structure")


def attribute(mask: np.ndarray, instance_ids: np.ndarray, categories: Mapping[int, int], label: int) -> str:
    """The place (one of PLACES) of one detection: what lies under most of its mask.

    ``categories``: instance id -> category id (0 for non-target furniture); ids missing from it
    count as ``other_object``.
    """
    under = instance_ids[mask]
    if under.size == 0:
        return "structure"
    ids, counts = np.unique(under, return_counts=True)
    top = int(ids[counts.argmax()])
    if top == 0:
        return "structure"
    category = int(categories.get(top, 0))
    if category == 0:
        return "other_object"
    return "target" if category == int(label) else "target_mislabel"


def audit_table(detections: pd.DataFrame, thresholds: list[float]) -> pd.DataFrame:
    """Rows ``all`` and ``u>delta`` per threshold: detection count and the share in each place.

    ``detections``: one row per detection with columns ``u`` and ``place``.
    """
    rows = []
    subsets = [("all", np.ones(len(detections), bool))] + [(f"u>{t:g}", (detections["u"] > t).to_numpy()) for t in thresholds]
    for name, keep in subsets:
        places = detections.loc[keep, "place"]
        n = int(keep.sum())
        rows.append({"detections": name, "count": n,
                     **{p: (float((places == p).mean()) if n else float("nan")) for p in PLACES}})
    return pd.DataFrame(rows)


def markdown(table: pd.DataFrame, frames: int) -> str:
    header = "| detections | count | " + " | ".join(PLACES) + " |"
    lines = [header, "|" + "---|" * (len(PLACES) + 2)]
    for r in table.itertuples(index=False):
        cells = " | ".join("-" if np.isnan(getattr(r, p)) else f"{100 * getattr(r, p):.0f} %" for p in PLACES)
        lines.append(f"| {r.detections} | {r.count} | {cells} |")
    return f"{frames} frames; share of detections by what lies under most of their mask.\n\n" + "\n".join(lines) + "\n"


def report_markdown(table: pd.DataFrame, frames: int, stamp: str) -> str:
    """audit.md: heading, stamp line and the table of shares (``markdown``)."""
    return f"# Where uncertain detections lie\n\n> {stamp}\n\n" + markdown(table, frames)
