"""``executor: ray``: collect, detect and score run their units on a private Ray instance bound to
127.0.0.1 (dashboard off, 2 CPUs, every test bounded in time), and give the local run's tables
row for row; a killed worker is retried, a killed driver resumes, a unit that fails for good is
named and the finished ones are kept, and nothing the instance opens listens beyond loopback."""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml

from curator.pipeline.executor import RaySettings
from curator.pipeline.manifest import PROGRESS
from curator.sources.synthetic import SyntheticLogSpec, write_rosbag
from support.pipelines import load_dict, read_table, run_pipeline

# ray is imported only through curator's connect(), which must set Ray's single-machine switch first;
# under pytest-xdist every test that starts Ray runs on one worker (tests/conftest.py)
pytestmark = [pytest.mark.timeout(240), pytest.mark.xdist_group("ray"),
              pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="the [ray] extra is not installed")]

RAY = {"num_cpus": 2}  # a private instance: address null, 2 CPUs, one per worker
SETTINGS = {"device": "cpu", "image_width": 48, "image_height": 48}


@pytest.fixture(scope="module")
def ray_instance():
    """One private instance for the module, started the way `curator run` starts it."""
    from curator.pipeline.ray_executor import connect

    ray = connect(RaySettings(**RAY))
    yield ray
    ray.shutdown()


def sim_spec(workdir: Path, executor: str, steps: int = 8, episodes: int = 2) -> dict:
    return {"workdir": str(workdir), "seed": 3,
            "settings": {**SETTINGS, "executor": executor, "ray": RAY},
            "stages": [
                {"name": "pretrain", "type": "pretrain", "params": {"images": 8, "val_images": 0, "epochs": 1, "batch_size": 8}},
                {"name": "collect", "type": "collect", "params": {"scenes": 2, "episodes_per_scene": episodes, "steps": steps}},
                {"name": "detect", "type": "detect", "inputs": ["collect", "pretrain"], "params": {"batch_size": 4}},
                {"name": "score", "type": "score", "inputs": ["collect", "detect"], "params": {"map_size_m": 8.0, "voxel_m": 0.2}},
            ]}


TABLES = [("collect", "frames"), ("collect", "instances"), ("detect", "detections"), ("score", "scores")]


def assert_same_tables(a: Path, b: Path, tables=TABLES) -> None:
    for stage, table in tables:
        ta, tb = read_table(a, stage, table), read_table(b, stage, table)
        assert ta.num_rows > 0, f"{stage}.{table} is empty"
        assert ta.equals(tb), f"{stage}.{table} differs between the local and the Ray run"


@pytest.fixture(scope="module")
def local_sim_run(tmp_path_factory):
    """The reference: the sim pipeline under the local executor, torch on one thread, as each Ray
    worker of 1 CPU runs it (torch's CPU sums depend on the thread count in their last bit)."""
    import torch

    tmp = tmp_path_factory.mktemp("local")
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        run_pipeline(sim_spec(tmp / "work", "local"), tmp)
    finally:
        torch.set_num_threads(before)
    return tmp / "work"


def ray_workdir(tmp_path: Path, local: Path) -> Path:
    """A fresh workdir holding the reference's pretrained model, so only collect, detect and score run."""
    work = tmp_path / "work"
    shutil.copytree(local / "pretrain", work / "pretrain")
    return work


def test_sim_pipeline_tables_equal_local(ray_instance, local_sim_run, tmp_path):
    work = ray_workdir(tmp_path, local_sim_run)
    results = run_pipeline(sim_spec(work, "ray"), tmp_path)
    assert [r.status for r in results] == ["cached", "ran", "ran", "ran"]
    assert_same_tables(local_sim_run, work)
    # the executor is not part of the cache keys: the same key for every stage that ran
    ran = (work / "curator.lock").read_text().splitlines()
    assert len(ran) == 3 and set(ran) <= set((local_sim_run / "curator.lock").read_text().splitlines())
    assert json.loads((work / "detect" / "manifest.json").read_text())["summary"]["model_id"].startswith("curator-")


def test_a_stage_can_override_the_executor(ray_instance, local_sim_run, tmp_path):
    work = ray_workdir(tmp_path, local_sim_run)
    spec = sim_spec(work, "local")
    spec["stages"][2]["executor"] = "ray"  # detect alone on Ray
    run_pipeline(spec, tmp_path)
    assert_same_tables(local_sim_run, work)


def _recordings(folder: Path, corrupt: int | None = None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for i, n in enumerate((7, 5, 6)):
        path = folder / f"run{i}.bag"
        write_rosbag(path, SyntheticLogSpec(n_frames=n, start_time=1_700_000_000.0 + 100 * i), fmt="ros1")
        if i == corrupt:
            data = path.read_bytes()
            path.write_bytes(data[: len(data) // 2])
    return folder


def recording_spec(workdir: Path, recordings: Path, executor: str) -> dict:
    return {"workdir": str(workdir), "settings": {"device": "cpu", "executor": executor, "ray": RAY},
            "stages": [{"name": "collect", "type": "collect", "params": {"source": "rosbag", "rosbag": {"path": str(recordings)}}}]}


def test_recordings_tables_equal_local(ray_instance, tmp_path):
    recordings = _recordings(tmp_path / "recs")
    for run, executor in (("a", "local"), ("b", "ray")):
        (tmp_path / run).mkdir()
        run_pipeline(recording_spec(tmp_path / run / "work", recordings, executor), tmp_path / run)
    assert_same_tables(tmp_path / "a" / "work", tmp_path / "b" / "work", [("collect", "frames")])
    summary = json.loads((tmp_path / "b" / "work" / "collect" / "manifest.json").read_text())["summary"]
    assert summary["recordings"] == 3 and summary["frames"] == read_table(tmp_path / "b" / "work", "collect", "frames").num_rows


def test_a_unit_failing_for_good_is_named_and_the_finished_units_are_kept(ray_instance, tmp_path):
    recordings = _recordings(tmp_path / "recs", corrupt=1)
    with pytest.raises(RuntimeError) as err:
        run_pipeline(recording_spec(tmp_path / "work", recordings, "ray"), tmp_path)
    message = str(err.value)
    assert "unit 'rosbag-00001' of stage 'collect' failed: SourceError" in message and "run1.bag" in message
    assert "2 of 3 units are finished and kept" in message
    progress = [json.loads(line) for line in (tmp_path / "work" / "collect" / PROGRESS).read_text().splitlines()]
    assert sorted(r["unit"] for r in progress) == ["rosbag-00000", "rosbag-00002"]
    for record in progress:
        for shard in record["shards"]["frames"]:
            assert (tmp_path / "work" / "collect" / shard["file"]).is_file()


def _worker_running_a_unit() -> int | None:
    """The pid of a Ray worker process busy with a unit (Ray titles it after the method)."""
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if (entry / "cmdline").read_bytes().startswith(b"ray::UnitWorker.run"):
                    return int(entry.name)
            except OSError:
                continue
    return None


COLLECT_TABLES = TABLES[:2]


def collect_spec(workdir: Path, executor: str, steps: int = 8) -> dict:
    """The sim pipeline up to collect: the stage the kills below hit (its first units are the
    first a worker runs); detect and score on Ray are checked above."""
    spec = sim_spec(workdir, executor, steps)
    spec["stages"] = spec["stages"][:2]
    return spec


def test_a_killed_worker_is_retried_and_the_tables_still_match(ray_instance, local_sim_run, tmp_path):
    work = ray_workdir(tmp_path, local_sim_run)
    pipeline = load_dict(collect_spec(work, "ray"), tmp_path)
    from curator.pipeline.runner import plan, run_pipeline as run

    killed: list[int] = []

    def kill_one_worker():
        deadline = time.monotonic() + 120
        while not killed and time.monotonic() < deadline:
            pid = _worker_running_a_unit()
            if pid is not None:
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
            time.sleep(0.01)

    killer = threading.Thread(target=kill_one_worker, daemon=True)
    killer.start()
    results = run(pipeline, plan(pipeline))
    killer.join(timeout=1)
    assert killed, "no worker was seen running a unit"
    assert [r.status for r in results] == ["cached", "ran"], [r.error for r in results]
    assert_same_tables(local_sim_run, work, COLLECT_TABLES)


def test_a_killed_driver_resumes(local_sim_run, tmp_path):
    """`curator run` with executor ray, SIGKILLed after its first finished episode, then run again."""
    work = ray_workdir(tmp_path, local_sim_run)
    path = tmp_path / "pipeline.yaml"
    path.write_text(yaml.safe_dump(collect_spec(work, "ray", steps=20)))
    command = [sys.executable, "-m", "curator.cli", "run", str(path)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    driver = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    progress = work / "collect" / PROGRESS
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and driver.poll() is None:
        if progress.exists() and progress.read_text().count("\n") >= 1:
            break
        time.sleep(0.05)
    assert driver.poll() is None, "the run finished before it could be killed"
    os.killpg(driver.pid, signal.SIGKILL)  # the driver and the Ray instance it started
    driver.wait()
    finished = progress.read_text().count("\n")
    assert 1 <= finished < 4
    rerun = subprocess.run(command, env=env, capture_output=True, text=True, timeout=200)
    assert rerun.returncode == 0, rerun.stdout + rerun.stderr
    assert "resum" in rerun.stdout + rerun.stderr
    reference = tmp_path / "reference"
    reference_spec = collect_spec(reference, "local", steps=20)
    shutil.copytree(local_sim_run / "pretrain", reference / "pretrain")
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        run_pipeline(reference_spec, tmp_path)
    finally:
        torch.set_num_threads(before)
    assert_same_tables(reference, work, COLLECT_TABLES)


def _loopback(hex_address: str) -> bool:
    host = hex_address.split(":")[0]
    return host in ("0100007F", "00000000000000000000000001000000", "0000000000000000FFFF00000100007F")


def _descendants(pid: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(entry.name))
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        if p not in out:
            out.add(p)
            todo.extend(children.get(p, []))
    return out


def _listening(pids: set[int]) -> list[tuple[int, str]]:
    """(pid, hex local address) of every TCP socket in LISTEN state that ``pids`` hold."""
    inodes: dict[str, int] = {}
    for pid in pids:
        try:
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                target = os.readlink(fd)
                if target.startswith("socket:["):
                    inodes[target[8:-1]] = pid
        except OSError:
            continue
    found = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] == "0A" and fields[9] in inodes:  # 0A: LISTEN
                found.append((inodes[fields[9]], fields[1]))
    return found


def test_the_private_instance_listens_on_loopback_only(ray_instance):
    assert ray_instance.util.get_node_ip_address() == "127.0.0.1"
    pids = _descendants(os.getpid())
    listening = _listening(pids)
    assert len(listening) >= 3, "expected the GCS, the raylet and the driver to listen"
    beyond = [(pid, Path(f"/proc/{pid}/cmdline").read_bytes()[:40], addr) for pid, addr in listening if not _loopback(addr)]
    assert beyond == [], f"listening beyond loopback: {beyond}"


def test_ray_absent_gives_a_clear_error(tmp_path, monkeypatch, wide_cli_output):
    from typer.testing import CliRunner

    from curator.cli import app

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    path = tmp_path / "p.yaml"
    path.write_text(yaml.safe_dump(recording_spec(tmp_path / "work", _recordings(tmp_path / "recs"), "ray")))
    result = CliRunner().invoke(app, ["run", str(path)])
    assert result.exit_code != 0
    assert "pip install -e '.[ray]'" in result.output and "Traceback" not in result.output


def test_executor_ray_on_a_stage_that_runs_in_one_process_is_refused(tmp_path):
    from curator.pipeline.config import PipelineError

    spec = sim_spec(tmp_path / "work", "local")
    spec["stages"][0]["executor"] = "ray"
    with pytest.raises(PipelineError, match=r"stages\[0\]\.executor.*'pretrain' runs in one process; executor 'ray' applies to collect, detect, score"):
        load_dict(spec, tmp_path)


def test_pool_size():
    from curator.pipeline.ray_executor import pool_size

    assert pool_size({"CPU": 8.0}, RaySettings(), pending=100) == 8
    assert pool_size({"CPU": 8.0}, RaySettings(num_cpus_per_task=3), pending=100) == 2
    assert pool_size({"CPU": 8.0, "GPU": 1.0}, RaySettings(num_gpus_per_task=0.5), pending=100) == 2
    assert pool_size({"CPU": 8.0}, RaySettings(), pending=3) == 3
    assert pool_size({"CPU": 8.0}, RaySettings(workers=5), pending=100) == 5
    assert pool_size({"CPU": 0.5}, RaySettings(), pending=4) == 1


def test_no_cluster_at_address_auto_is_a_clear_error(tmp_path, wide_cli_output):
    """Nothing runs `ray start`, so address auto finds no cluster (once this process has left the
    module's private instance: one run talks to one cluster)."""
    from typer.testing import CliRunner

    from curator.cli import app

    ray = sys.modules.get("ray")  # imported by the tests above, never here: see pytestmark
    if ray is not None and ray.is_initialized():
        ray.shutdown()

    path = tmp_path / "p.yaml"
    spec = recording_spec(tmp_path / "work", _recordings(tmp_path / "recs"), "ray")
    spec["settings"]["ray"] = {"address": "auto"}
    path.write_text(yaml.safe_dump(spec))
    result = CliRunner().invoke(app, ["run", str(path)], env={"RAY_ADDRESS": ""})
    assert result.exit_code != 0
    assert "cannot reach the Ray cluster at settings.ray.address 'auto'" in result.output and "ray start --head" in result.output
    assert "Traceback" not in result.output
