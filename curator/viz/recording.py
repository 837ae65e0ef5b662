"""`curator inspect`: a run's workdir -> one Rerun recording (a file, a spawned viewer or a server).

The ``.rrd`` format is specific to the Rerun SDK version that wrote it, so every saved recording
gets a JSON sidecar ``<file>.rrd.json`` with ``rerun_sdk_version`` (and the workdir, episodes
and the stages it was made from); :func:`sdk_manifest_extra` gives stages the same version for
their manifests.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Literal

import rerun as rr

from curator import __version__
from curator.store.tables import atomic_write_bytes
from curator.viz.blueprint import build_blueprint
from curator.viz.log import log_episode, log_static_context
from curator.viz.map_data import episode_map
from curator.viz.run_data import InspectError, find_stages, list_episodes, load_episode
from curator.viz.serve import GRPC_PORT, LOOPBACK, WEB_PORT, ViewerProcess, ViewerStartError, start_rerun

log = logging.getLogger("curator")

APPLICATION_ID = "curator"
DEFAULT_RRD = "inspect.rrd"
"""Where `curator inspect WORKDIR` saves by default: ``<workdir>/inspect.rrd`` (a file, so
``curator status`` does not take it for a stage folder)."""
SIDECAR_SUFFIX = ".json"

Mode = Literal["save", "spawn", "serve"]


@dataclass
class Inspection:
    meta: dict[str, Any]
    """What the sidecar holds: rerun_sdk_version, workdir, episodes (with counts), stages, ..."""
    recording: rr.RecordingStream
    viewer: ViewerProcess | None = None
    """The viewer or server process of ``spawn`` / ``serve`` (``close()`` ends it)."""

    def close(self) -> None:
        """Disconnect the recording, then end the viewer's process tree (safe to call twice).

        In that order: a stream still connected to a stopped server makes rerun-sdk retry and log
        "Failed to flush sink: gRPC connection severed" when it is flushed or dropped, up to exit.
        """
        self.recording.disconnect()
        if self.viewer is not None:
            self.viewer.stop()


def sdk_manifest_extra() -> dict[str, str]:
    """For a stage summary: ``{"_manifest_extra": sdk_manifest_extra()}`` records the Rerun SDK."""
    return {"rerun_sdk": rr.__version__}


def sidecar_path(rrd: Path) -> Path:
    return rrd.with_name(rrd.name + SIDECAR_SUFFIX)


def new_recording(recording_id: str | None = None) -> rr.RecordingStream:
    """A recording stream that is not the global one (nothing else logs into it by accident),
    with the ``frame`` timeline only (no wall-clock ``log_time``)."""
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
    rec.set_log_time_enabled(False)
    return rec


def inspect_run(
    workdir: Path,
    episodes: Sequence[int] | None = None,
    *,
    mode: Mode = "save",
    save_path: Path | None = None,
    on_episode: Callable[[int, int], None] | None = None,
    replay: bool = True,
    host: str = LOOPBACK,
    grpc_port: int = GRPC_PORT,
    web_port: int = WEB_PORT,
    collect: str | None = None,
) -> Inspection:
    """Log a run's frames, detections, scores, selections and maps into one recording.

    ``mode="save"`` writes ``save_path`` (default ``<workdir>/inspect.rrd``) and its JSON sidecar;
    ``"spawn"`` starts a local viewer; ``"serve"`` starts a gRPC server with the web viewer (the
    caller keeps it alive and stops it); both listen on ``host`` only (default loopback, see
    curator.viz.serve). ``on_episode(done, total)`` reports progress.
    ``replay=False`` skips replaying episodes whose saved map lacks per-voxel disagreement
    (faster; that 3D view stays empty). Without a saved map the episode is always replayed.
    ``collect`` names the stage whose frames are shown (default: the one the later stages read;
    curator.viz.run_data.find_stages).
    Returns the sidecar's content (also for spawn/serve, where nothing is written) and the
    recording stream (keep it referenced while a viewer or server is fed from it).
    """
    workdir = Path(workdir)
    stages = find_stages(workdir, collect)
    available = list_episodes(stages)
    if episodes:
        known = sorted({e.episode for e in available})
        unknown = [e for e in episodes if e not in known]
        if unknown:
            raise InspectError(f"episode(s) {unknown} not in {workdir} (it has episodes {known})")
        chosen = [e for e in available if e.episode in set(episodes)]  # every scene's episode N
    else:
        chosen = available
    keys = {s.name: {"type": s.manifest.type, "cache_key": s.manifest.cache_key} for s in stages.used()}
    recording_id = hashlib.sha256(json.dumps([keys, [e.episode for e in chosen]], sort_keys=True).encode()).hexdigest()[:32]
    blueprint = build_blueprint([(e.scene_id, e.episode) for e in chosen])

    rec = new_recording(recording_id)
    target: Path | None = None
    viewer: ViewerProcess | None = None
    if mode == "save":
        target = Path(save_path) if save_path is not None else workdir / DEFAULT_RRD
        target.parent.mkdir(parents=True, exist_ok=True)
        rec.save(target, default_blueprint=blueprint)
    elif mode in ("spawn", "serve"):
        try:
            viewer = start_rerun("viewer" if mode == "spawn" else "server", host, grpc_port, web_port)
        except ViewerStartError as exc:
            raise InspectError(f"--{mode}: {exc}") from None
    else:
        raise ValueError(f"unknown mode {mode!r}; use save, spawn or serve")
    try:
        if viewer is not None:
            rec.connect_grpc(viewer.grpc_url, default_blueprint=blueprint)
        return _log_run(rec, stages, chosen, keys, recording_id, workdir, target, viewer, replay, on_episode)
    except BaseException:  # a failure or Ctrl-C while logging: the viewer must not outlive curator
        Inspection({}, rec, viewer).close()
        raise


def _log_run(rec, stages, chosen, keys, recording_id, workdir, target, viewer, replay, on_episode) -> Inspection:
    """Log the chosen episodes into the open recording; the Inspection of ``inspect_run``."""
    log_static_context(rec, stages.categories)
    logged = []
    for i, info in enumerate(chosen):
        data = load_episode(stages, info)
        vmap = episode_map(stages, data, replay_disagreement=replay)
        counts = log_episode(rec, data, vmap)
        logged.append({"episode": info.episode, "scene_id": info.scene_id, **counts,
                       "map_source": None if vmap is None else vmap.source})
        if on_episode is not None:
            on_episode(i + 1, len(chosen))
    rec.flush()
    meta: dict[str, Any] = {
        "rerun_sdk_version": rr.__version__,
        "curator_version": __version__,
        "application_id": APPLICATION_ID,
        "recording_id": recording_id,
        "workdir": str(workdir.resolve()),
        "episodes": logged,
        "stages": keys,
        "categories": list(stages.categories.names),
        "created_at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    if target is not None:
        rec.disconnect()  # closes the file sink: the .rrd is complete on return
        meta["rrd"] = str(target.resolve())
        atomic_write_bytes(sidecar_path(target), json.dumps(meta, indent=2).encode())
    if viewer is not None:
        meta["server_uri"] = viewer.grpc_url
        meta["bind"] = viewer.host
        if viewer.web_url is not None:
            meta["web_viewer_url"] = viewer.web_url
    return Inspection(meta, rec, viewer)
