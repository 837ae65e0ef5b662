"""Entity paths of a curator recording, declared once (no Rerun import here).

One recording holds every inspected episode side by side under ``<scene_id>/episode-NNNNN/``
(episodes are keyed by scene and episode index, as the detect and score stages key them); all
episodes share the ``frame`` timeline (sequence = ``frame_index``). Inside one episode::

    scene-007/episode-00003/
        world/                      ViewCoordinates (x east, y north, z up), static
            camera/                 Transform3D per frame (camera-to-world pose)
                image/              Pinhole (static when the intrinsics never change)
                    rgb             EncodedImage per frame
                    depth           EncodedDepthImage (16-bit PNG, meter = 1000) per frame
                    pred            SegmentationImage painted from detection masks
                    gt              SegmentationImage from ground-truth instance ids (sim only)
                    map_labels      SegmentationImage of the 3D map's labels (a pseudo_label stage)
                    detections      Boxes2D: class, score, u, entropy
            trajectory              LineStrips3D of the camera positions, static
            selected                Points3D at the chosen frames' camera positions, static
            map/
                objects             Boxes3D: voxels whose argmax is a category (class colours)
                surfaces            Points3D: voxels whose argmax is background (grey)
                disagreement        Points3D: voxels coloured by accumulated KL (second 3D view)
        topdown/
            map                     Image: explored / obstacle / argmax category, north up
            trajectory              LineStrips2D, static
            agent                   Points2D per frame
        scores/
            uncertainty/<column>    Scalars per frame (u, entropy, margin, least confidence)
            map/disagreement        Scalars per frame (KL, nats)
            exploration/<column>    Scalars per frame (coverage gain, label inconsistency, n_objects)
            <group>/threshold/<select stage>_<column>   a select rule's threshold (a flat line)
        selected/
            score/<select stage>    Scalars at chosen frames only (value = the selection score)
            log                     TextLog at chosen frames: rule, rank, score, the frame's scores

The one annotation context (category names and colours) is logged static at the root, so every
segmentation image, box and voxel below inherits it.
"""

from __future__ import annotations

from dataclasses import dataclass

ANNOTATIONS = "/"
"""Where the single static AnnotationContext lives (inherited by every entity)."""

TIMELINE = "frame"
"""The one timeline: sequence number = the frames table's ``frame_index``."""

UNCERTAINTY_COLUMNS = ("u_max", "u_mean", "entropy_max", "entropy_mean", "margin_max", "least_confidence_max")
MAP_COLUMNS = ("disagreement",)
EXPLORATION_COLUMNS = ("coverage_gain_m2", "label_inconsistency", "n_objects")
SCORE_GROUPS = {"uncertainty": UNCERTAINTY_COLUMNS, "map": MAP_COLUMNS, "exploration": EXPLORATION_COLUMNS}
"""Score columns by plot: each group is one time-series view (values of one scale together)."""


def episode_root(scene_id: str, episode: int) -> str:
    return f"{_part(scene_id)}/episode-{episode:05d}"


@dataclass(frozen=True)
class EpisodePaths:
    """Every entity path of one episode (see the module docstring for the tree)."""

    root: str

    @classmethod
    def of(cls, scene_id: str, episode: int) -> EpisodePaths:
        return cls(episode_root(scene_id, episode))

    @property
    def world(self) -> str:
        return f"{self.root}/world"

    @property
    def camera(self) -> str:
        return f"{self.world}/camera"

    @property
    def image(self) -> str:
        return f"{self.camera}/image"

    @property
    def rgb(self) -> str:
        return f"{self.image}/rgb"

    @property
    def depth(self) -> str:
        return f"{self.image}/depth"

    @property
    def pred(self) -> str:
        return f"{self.image}/pred"

    @property
    def gt(self) -> str:
        return f"{self.image}/gt"

    @property
    def map_labels(self) -> str:
        return f"{self.image}/map_labels"

    @property
    def detections(self) -> str:
        return f"{self.image}/detections"

    @property
    def trajectory(self) -> str:
        return f"{self.world}/trajectory"

    @property
    def selected_points(self) -> str:
        return f"{self.world}/selected"

    @property
    def map(self) -> str:
        return f"{self.world}/map"

    @property
    def map_objects(self) -> str:
        return f"{self.map}/objects"

    @property
    def map_surfaces(self) -> str:
        return f"{self.map}/surfaces"

    @property
    def map_disagreement(self) -> str:
        return f"{self.map}/disagreement"

    @property
    def topdown(self) -> str:
        return f"{self.root}/topdown"

    @property
    def topdown_map(self) -> str:
        return f"{self.topdown}/map"

    @property
    def topdown_trajectory(self) -> str:
        return f"{self.topdown}/trajectory"

    @property
    def topdown_agent(self) -> str:
        return f"{self.topdown}/agent"

    @property
    def scores(self) -> str:
        return f"{self.root}/scores"

    def score_group(self, group: str) -> str:
        return f"{self.scores}/{group}"

    def score(self, column: str) -> str:
        group = next((g for g, cols in SCORE_GROUPS.items() if column in cols), "other")
        return f"{self.score_group(group)}/{column}"

    @property
    def selected(self) -> str:
        return f"{self.root}/selected"

    def selected_by(self, select_stage: str) -> str:
        return f"{self.selected}/score/{_part(select_stage)}"

    def threshold(self, select_stage: str, column: str) -> str:
        """A select stage's threshold on one score column, drawn in that column's plot."""
        group = self.score(column).rsplit("/", 1)[0]
        return f"{group}/threshold/{_part(select_stage)}_{_part(column)}"

    @property
    def selected_scores(self) -> str:
        return f"{self.selected}/score"

    @property
    def selection_log(self) -> str:
        return f"{self.selected}/log"


def _part(name: str) -> str:
    """A rule name as one safe entity-path part."""
    safe = "".join(c if c.isalnum() or c in "_-" else "_" for c in name)
    return safe or "rule"
