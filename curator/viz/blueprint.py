"""The viewer layout, built in one place.

One tab per episode; inside each tab::

    +---------------------------+----------------------+---------------------+
    | 3D: semantic map (class)  | camera: RGB + pred   | uncertainty: u, H,  |
    |  trajectory, camera,      |  seg + boxes         |  margin, LC + delta |
    |  chosen frames            +----------+-----------+---------------------+
    |                           | depth    | GT seg    | map disagreement KL |
    +---------------------------+----------+-----------+---------------------+
    | 3D: map by disagreement   | top-down map         | coverage, SC incons.|
    |  (sum of KL per voxel)    |  + trajectory, agent +---------------------+
    |                           |                      | chosen: score, log  |
    +---------------------------+----------------------+---------------------+

with the time panel (collapsed to its scrubber) on the ``frame`` timeline; the blueprint and
selection side panels start collapsed.
"""

from __future__ import annotations

from collections.abc import Sequence

import rerun.blueprint as rrb

from curator.viz import paths
from curator.viz.paths import EpisodePaths


def episode_layout(scene_id: str, episode: int, title: str | None = None) -> rrb.Container:
    p = EpisodePaths.of(scene_id, episode)
    image_layers = [f"- {e}" for e in (p.depth, p.pred, p.gt, p.map_labels, p.detections)]  # 3D keeps the frustum + RGB
    world_3d = rrb.Vertical(
        rrb.Spatial3DView(name="map: argmax class", origin=p.world,
                          contents=["+ $origin/**", f"- {p.map_disagreement}", *image_layers]),
        rrb.Spatial3DView(name="map: disagreement (sum KL)", origin=p.world,
                          contents=["+ $origin/**", f"- {p.map_objects}", *image_layers]),
        row_shares=[3, 2],
    )
    camera = rrb.Vertical(
        rrb.Spatial2DView(name="camera: RGB, predicted segmentation, detections", origin=p.image,
                          contents=[f"+ {p.rgb}", f"+ {p.pred}", f"+ {p.detections}"]),
        rrb.Horizontal(
            rrb.Spatial2DView(name="depth", origin=p.image, contents=[f"+ {p.depth}"]),
            rrb.Spatial2DView(name="ground truth", origin=p.image, contents=[f"+ {p.rgb}", f"+ {p.gt}"]),
            rrb.Spatial2DView(name="3D map's labels", origin=p.image, contents=[f"+ {p.rgb}", f"+ {p.map_labels}"]),
        ),
        rrb.Spatial2DView(name="top-down map", origin=p.topdown),
        row_shares=[3, 2, 3],
    )
    plots = rrb.Vertical(
        rrb.TimeSeriesView(name="uncertainty: u, entropy, margin, least confidence", origin=p.score_group("uncertainty")),
        rrb.TimeSeriesView(name="map disagreement KL(m_t || M_t-1), nats", origin=p.score_group("map")),
        rrb.TimeSeriesView(name="coverage gain m², label inconsistency, objects", origin=p.score_group("exploration")),
        rrb.TimeSeriesView(name="chosen frames (selection score)", origin=p.selected_scores),
        rrb.TextLogView(name="chosen frames", origin=p.selection_log),
    )
    return rrb.Horizontal(world_3d, camera, plots, column_shares=[4, 3, 3], name=title or f"episode {episode} · {scene_id}")


def build_blueprint(episodes: Sequence[tuple[str, int]]) -> rrb.Blueprint:
    """The whole layout: a tab per (scene_id, episode_index) (the first one open), time panel on ``frame``."""
    tabs = [episode_layout(scene, ep) for scene, ep in episodes]
    root = tabs[0] if len(tabs) == 1 else rrb.Tabs(*tabs, active_tab=0)
    return rrb.Blueprint(
        root,
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline=paths.TIMELINE, state="collapsed"),  # the scrubber, without the streams tree
    )
