"""``batch --engine ray --ray-address auto`` on a real Ray cluster, as docs/BATCH.md tells a user
to run it: a head node and a second node started with ``ray start`` (each its own CPUs and
temporary folder), four logs, the manifest, every output byte for byte what the local engine
writes, and tasks on both nodes; then exactly this cluster's processes stopped (``ray stop``
would stop every Ray on the machine)."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import roswriters as rw
from helpers import run

from akfs_log.synthetic import render_frames

pytestmark = pytest.mark.cluster
ray = pytest.importorskip("ray")
RAY = Path(sys.executable).with_name("ray")


def _free_ports(n: int) -> list[int]:
    sockets = [socket.socket() for _ in range(n)]
    for s in sockets:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in sockets]
    for s in sockets:
        s.close()
    return ports


def _ours(folders: list[Path]) -> list[int]:
    """The pids whose command line names one of ``folders`` (every process of a Ray node does:
    its session folder is in its temporary folder)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            line = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if any(str(f) in line for f in folders):
            found.append(int(entry.name))
    return found


def _stop(folders: list[Path]) -> None:
    """SIGTERM, then SIGKILL after 10 s, to exactly the processes of this cluster."""
    for sig, wait in ((signal.SIGTERM, 10.0), (signal.SIGKILL, 5.0)):
        for pid in _ours(folders):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, sig)
        deadline = time.monotonic() + wait
        while _ours(folders) and time.monotonic() < deadline:
            time.sleep(0.2)
        if not _ours(folders):
            return


@contextmanager
def cluster() -> Iterator[tuple[str, list[Path]]]:
    """A head node and a second node on this machine, one CPU each (``ray start``), each in a
    temporary folder of its own (short: Ray's socket paths must fit in 107 bytes)."""
    folders = [Path(tempfile.mkdtemp(prefix="akfs-ray-", dir="/tmp")) for _ in range(2)]
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    gcs, *ports = _free_ports(13)
    address = f"127.0.0.1:{gcs}"

    def start(folder: Path, own: list[int], *role: str) -> None:
        manager, objects, agent, grpc, metrics, runtime_env = own[:6]
        command = [
            str(RAY), "start", *role, "--num-cpus=1", f"--temp-dir={folder}",
            "--node-ip-address=127.0.0.1", f"--node-manager-port={manager}",
            f"--object-manager-port={objects}", f"--dashboard-agent-listen-port={agent}",
            f"--dashboard-agent-grpc-port={grpc}", f"--metrics-export-port={metrics}",
            f"--runtime-env-agent-port={runtime_env}", "--disable-usage-stats",
        ]  # fmt: skip
        done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=180)
        assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]

    try:
        start(folders[0], ports[:6], "--head", f"--port={gcs}", "--include-dashboard=false")
        start(folders[1], ports[6:], f"--address={address}")
        yield address, folders
    finally:
        _stop(folders)
        for folder in folders:
            shutil.rmtree(folder, ignore_errors=True)


def _alive_nodes(address: str) -> list[str]:
    code = (
        f"import ray, json; ray.init(address={address!r}, logging_level='ERROR', "
        "log_to_driver=False); print(json.dumps([n['NodeID'] for n in ray.nodes() if n['Alive']]))"
    )
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def fleet(tmp_path_factory) -> Path:
    """Four ROS 2 MCAP logs (rosbags) of 30 walking frames each, seeds apart."""
    root = tmp_path_factory.mktemp("cluster") / "logs"
    root.mkdir()
    for i in range(4):
        frames = [r.frame for r in render_frames("walking", frames=30, size=(64, 48), seed=i)]
        bag = rw.write_rosbag2(root / f"bag{i}", frames)
        next(bag.glob("*.mcap")).rename(root / f"log{i}.mcap")
        shutil.rmtree(bag)
    return root


def test_batch_on_a_two_node_ray_cluster_writes_what_the_local_engine_writes(tmp_path, fleet):
    local = tmp_path / "local"
    done = run("batch", fleet, "--out-dir", local, "--engine", "local", "--quiet")
    assert done.exit_code == 0, done.output
    with cluster() as (address, folders):
        nodes = _alive_nodes(address)
        assert len(nodes) == 2, nodes
        out = tmp_path / "cluster"
        # as docs/BATCH.md says to run it on a node of the cluster: --ray-address auto (which
        # finds this cluster by RAY_ADDRESS, not another Ray that may run on the machine)
        env = {**os.environ, "RAY_ADDRESS": address, "RAY_USAGE_STATS_ENABLED": "0"}
        batch = subprocess.run(
            [sys.executable, "-m", "akfs_log", "batch", str(fleet), "--out-dir", str(out),
             "--engine", "ray", "--ray-address", "auto", "--quiet"],
            env=env, capture_output=True, text=True, timeout=600,
        )  # fmt: skip
        assert batch.returncode == 0, batch.stdout[-3000:] + batch.stderr[-3000:]
        assert _ours(folders)  # (the cluster is still up: it is this test's to stop)
    assert not _ours(folders)  # exactly its processes gone, nothing of it left behind
    lines = [json.loads(raw) for raw in (out / "manifest.jsonl").read_text().splitlines()]
    assert sorted(Path(line["input"]).name for line in lines) == [f"log{i}.mcap" for i in range(4)]
    assert all(line["status"] == "ok" and line["frames"] == 30 for line in lines), lines
    assert {line["node"] for line in lines} == set(nodes)  # tasks ran on both nodes
    for i in range(4):
        assert (out / f"log{i}.mcap").read_bytes() == (local / f"log{i}.mcap").read_bytes()
