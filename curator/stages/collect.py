"""The ``collect`` stage: run an embodied agent and write what it saw (frames + instances).

``source`` picks where frames come from: ``sim`` (the built-in simulator, here), or recorded
robot data (curator.sources: ``rosbag`` bags and MCAP, ``tum`` RGB-D folders, ``lerobot``
datasets).
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, ValidationInfo, field_validator, model_validator

from curator.pipeline import StageContext, StageParams, stage
from curator.sources import RosbagSourceParams, TumSourceParams
from curator.sources.lerobot import LerobotSourceParams

RECORDED_SOURCES = ("rosbag", "tum", "lerobot")


class CollectParams(StageParams):
    source: Literal["sim", "rosbag", "tum", "lerobot"] = Field(
        "sim",
        description="Where frames come from: 'sim' = the built-in simulator; 'rosbag' = ROS 1/2 bags or MCAP "
        "files (params under `rosbag:`); 'tum' = TUM RGB-D folders (params under `tum:`); 'lerobot' = LeRobot "
        "datasets, layouts v3.0 and v2.x (params under `lerobot:`).",
    )
    scene_set: Literal["train", "val", "test"] = Field("train", description="Simulator scene set (disjoint houses per set).")
    scenes: int = Field(2, ge=1, le=10_000, description="Number of houses, taken in order from `first_scene`.")
    first_scene: int = Field(0, ge=0, description="Index of the first house in the set (scene id '<set>-<index>').")
    episodes_per_scene: int = Field(1, ge=1, le=1000, description="Episodes per house; each starts at a random navigable pose.")
    steps: int = Field(200, ge=1, le=500, description="Actions per episode (an episode has steps + 1 frames).")
    width: int | None = Field(None, ge=16, le=640, description="Image width; default settings.image_width.")
    height: int | None = Field(None, ge=16, le=480, description="Image height; default settings.image_height.")
    policy: str = Field(
        "random_goal",
        description="Policy: 'random' (random actions), 'random_goal' (walk to random navigable goals), 'learned' "
        "(the exploration policy of the train_policy stage among the inputs: eits, coverage, semantic_curiosity, random goals), "
        "or a policy that ships with curator by name: 'eits', 'coverage', 'semantic_curiosity' (curator.exploration.shipped).",
    )
    goals: Literal["sample", "argmax"] = Field(
        "sample", description="policy 'learned': draw each long-term goal from the policy's distribution (as in training) "
        "or take its most likely goal.",
        json_schema_extra={"cache": "when_set"},
    )
    depth_noise: bool = Field(False, description="Add Kinect-like depth noise and dropouts.")
    odometry_noise: bool = Field(False, description="Let the pose sensor drift (the true motion stays exact).")
    rgb_format: Literal["png", "jpeg"] = Field("png", description="Encoding of the rgb column.")
    rerun_live: bool = Field(False, description="Also log frames to <stage>/live.rrd (and $CURATOR_RERUN_URL) while collecting.",
                             json_schema_extra={"cache": False})
    # recorded robot logs (curator.sources; see data/README.md, "Bringing robot logs")
    rosbag: RosbagSourceParams | None = Field(None, description="source 'rosbag': recordings, topics, frames, alignment.")
    tum: TumSourceParams | None = Field(None, description="source 'tum': TUM RGB-D folders and alignment.")
    lerobot: LerobotSourceParams | None = Field(
        None, description="source 'lerobot': dataset folders, camera key, depth / pose / intrinsics keys, episodes.",
        json_schema_extra={"cache": "when_set"},
    )

    @field_validator(*RECORDED_SOURCES)
    @classmethod
    def _block_of_the_source(cls, block, info: ValidationInfo):
        """A source block beside another ``source`` would be ignored (the simulator would run instead)."""
        source = info.data.get("source")
        if block is not None and source is not None and info.field_name != source:
            raise ValueError(f"`{info.field_name}:` is set but source is {source!r}, so collect would ignore it"
                             + (" and run the simulator" if source == "sim" else "")
                             + f"; add `source: {info.field_name}` (or drop the `{info.field_name}:` block)")
        return block

    @model_validator(mode="after")
    def _recorded_source_params(self):
        if self.source in RECORDED_SOURCES and getattr(self, self.source) is None:
            raise ValueError(f"source {self.source!r} needs its params block `{self.source}:` (at least `path:`)")
        return self


def _collect_sim(ctx: StageContext, params: CollectParams) -> dict:
    from curator.sim.house import scene_ids
    from curator.exploration import SHIPPED_NAMES
    from curator.exploration.episodes import collect_episode
    from curator.exploration.walkers import POLICIES
    from curator.viz.live import live_recorder

    if params.policy not in POLICIES:
        raise ValueError(f"unknown policy {params.policy!r}; known: {', '.join(POLICIES)}")
    policy_kwargs: tuple = ()
    warning = None
    if params.policy == "learned":  # curator.exploration: the policy of a train_policy input stage
        source = ctx.input_of_types("train_policy")
        if source is None:
            raise ValueError(f"stage {ctx.stage_name!r}: policy 'learned' needs a train_policy stage among its inputs")
        policy = source.artifact("policy")  # the declared policy file; its folder holds the detector it was trained with
        # device and precision as set ('auto' resolves on whichever worker runs the episode)
        policy_kwargs = (("policy_dir", str(policy.parent if policy.is_file() else policy)), ("device", ctx.settings.device),
                         ("precision", ctx.settings.precision), ("deterministic", params.goals == "argmax"))
    elif params.policy in SHIPPED_NAMES:  # a policy that ships with curator: checked here, before any episode runs
        warning = _check_shipped(ctx, params.policy)
        policy_kwargs = (("device", ctx.settings.device), ("precision", ctx.settings.precision),
                         ("deterministic", params.goals == "argmax"))
    width = params.width or ctx.settings.image_width
    height = params.height or ctx.settings.image_height
    scenes = scene_ids(params.scene_set, params.scenes, params.first_scene)
    episodes = {}  # unit name -> (the episode it runs, whether it is its house's first)
    for k, sid in enumerate(scenes):
        for e in range(params.episodes_per_scene):
            unit = f"{sid}-ep{e:03d}"
            episodes[unit] = (_episode_spec(ctx, params, unit, k, sid, e, width, height, policy_kwargs), e == 0)
    frames = 0
    with live_recorder(ctx, params.rerun_live) as live:
        for unit, written in ctx.map_units(list(episodes), collect_episode, episodes, label="episodes"):
            frames += written
            if live.enabled:  # the unit may have run elsewhere: log what it committed
                live.log_instances(ctx.unit_table(unit, "instances"))
                live.log_frames(ctx.unit_table(unit, "frames"))
    summary = {"source": "sim", "scenes": len(scenes), "episodes": len(episodes), "frames_written": frames}
    if warning:
        summary["warning"] = warning
    if params.rerun_live:
        from curator.viz.recording import sdk_manifest_extra

        summary["_manifest_extra"] = sdk_manifest_extra()
    return summary


def _check_shipped(ctx: StageContext, name: str) -> str | None:
    """Refuse a shipped policy whose file, class set or map does not hold up, naming both values;
    warn when the bundled detector is not the one it was trained with (curator.exploration.shipped)."""
    from curator.exploration.shipped import check_shipped
    from curator.exploration.train import PolicyLoadError
    from curator.pipeline import StageInputError

    try:
        return check_shipped(name)
    except PolicyLoadError as e:
        raise StageInputError(f"stage {ctx.stage_name!r} params.policy {name!r}: {e}") from e


def _episode_spec(ctx: StageContext, params: CollectParams, unit: str, k: int, sid: str, e: int, width: int, height: int,
                  policy_kwargs: tuple):
    from curator.exploration.episodes import EpisodeSpec

    return EpisodeSpec(
        scene_id=sid,
        episode_index=k * params.episodes_per_scene + e,
        seed=ctx.unit_seed(unit),
        steps=params.steps,
        width=width,
        height=height,
        policy=params.policy,
        policy_kwargs=policy_kwargs,
        depth_noise=params.depth_noise,
        odometry_noise=params.odometry_noise,
        rgb_format=params.rgb_format,
    )


def _recording_fingerprint(params: CollectParams) -> str:
    """Recorded sources read files outside the workdir: their content (SHA-256) enters the cache
    key, so replacing a recording at the same path reruns collect (globs are expanded first)."""
    from curator.pipeline.manifest import file_fingerprint
    from curator.sources.common import recording_files

    block = getattr(params, params.source, None) if params.source in RECORDED_SOURCES else None
    if block is None:
        return ""
    return file_fingerprint(recording_files(block.paths()))


def _simulator_categories(params: CollectParams) -> str | None:
    """Recordings carry no categories; the simulator's houses hold the paper's six."""
    return None if params.source in RECORDED_SOURCES else "source 'sim': the simulator's houses hold the paper's six"


@stage("collect", params=CollectParams, outputs=("frames", "instances"), version="2",
       fingerprint=_recording_fingerprint, distributed=True, paths=tuple(f"{s}.path" for s in RECORDED_SOURCES),
       categories=_simulator_categories)
def collect(ctx: StageContext, params: CollectParams) -> dict:
    """Run an agent in the simulator, or read recorded robot data, and write the frames (and instances) tables."""
    if params.source == "sim":
        return _collect_sim(ctx, params)
    if params.source in RECORDED_SOURCES:  # recorded robot data: one unit per recording (LeRobot: per episode)
        from curator.sources.ingest import collect_recordings

        return collect_recordings(ctx, params.source, getattr(params, params.source))
    raise ValueError(f"unknown source {params.source!r}")
