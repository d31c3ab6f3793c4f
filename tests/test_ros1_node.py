"""The ROS 1 node for real: a roscore on a free port, ``rosbag play`` of a bag written here, the node,
and ``rostopic echo`` of its loops, which must be ``loopclosure run``'s on the same bag."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from bag_helpers import cli
from loopclosure.io import parse_loops

ROSPY = Path("/usr/lib/python3/dist-packages/rospy")
pytestmark = pytest.mark.skipif(
    shutil.which("roscore") is None or shutil.which("rosbag") is None or not ROSPY.is_dir(),
    reason="ROS 1 is not installed (bash .ci/ros1 installs Debian's ros-core, python3-rospy and the messages)")
GUARD_S = 180  # how long any one step may take before the test gives up (not a timing assertion)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(what: str, check, guard_s: float = GUARD_S):
    end = time.monotonic() + guard_s
    while time.monotonic() < end:
        value = check()
        if value:
            return value
        time.sleep(0.3)
    raise AssertionError(f"gave up waiting for {what}")


def stop(process: subprocess.Popen) -> None:
    """SIGINT (ROS nodes shut down cleanly on it), then SIGKILL if it does not exit."""
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(20)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


@pytest.fixture
def ros_env(tmp_path):
    env = dict(os.environ, ROS_MASTER_URI=f"http://127.0.0.1:{free_port()}", ROS_IP="127.0.0.1",
               ROS_HOME=str(tmp_path / "ros_home"), PYTHONUNBUFFERED="1")
    env.pop("ROS_HOSTNAME", None)
    port = env["ROS_MASTER_URI"].rsplit(":", 1)[1]
    started: list[subprocess.Popen] = []

    def start(*args, log: str):
        out = open(tmp_path / log, "w")
        process = subprocess.Popen(list(args), env=env, stdout=out, stderr=subprocess.STDOUT,
                                   stdin=subprocess.DEVNULL, cwd=tmp_path)
        started.append(process)
        return process

    def ros(*args, timeout=60) -> subprocess.CompletedProcess:
        return subprocess.run(list(args), env=env, capture_output=True, text=True, timeout=timeout,
                              stdin=subprocess.DEVNULL, cwd=tmp_path)

    start("roscore", "-p", port, log="roscore.log")
    wait_for("roscore", lambda: ros("rostopic", "list").returncode == 0)
    try:
        yield start, ros
    finally:
        for process in reversed(started):  # the node and echo first, roscore (and its rosmaster, rosout) last
            stop(process)


@pytest.fixture(scope="module")
def drive_bag(tmp_path_factory):
    from loopclosure.sim.bag import write_bag
    from loopclosure.sim.demo_world import DEMO_DRIVE, DEMO_WORLD
    from loopclosure.sim.sequence import SimConfig, SimSequence

    seq = SimSequence(SimConfig(frames=240, seed=1, width=160, height=120, world=DEMO_WORLD, drive=DEMO_DRIVE))
    return write_bag(seq, tmp_path_factory.mktemp("ros1") / "drive.bag", color=False, lidar=False)


def echoed(path: Path) -> list[dict]:
    """The messages ``rostopic echo`` printed, each a std_msgs/String holding JSON."""
    import json

    docs = [d for d in yaml.safe_load_all(path.read_text()) if d]
    return [json.loads(d["data"]) for d in docs]


def test_ros1_node_publishes_the_loops_of_run(drive_bag, ros_env, tmp_path):
    from loopclosure.datasets import open_source

    start, ros = ros_env
    source = f"bag:{drive_bag}?image=/camera/image_raw"
    frames = open_source(source)
    cli("run", source, "--out", str(tmp_path / "run"))
    expected = parse_loops((tmp_path / "run" / "loops.txt").read_text())
    assert sum(1 for row in expected if row) > 10

    node = start(sys.executable, "-m", "loopclosure_ros.ros1", "__name:=lc", "_image:=/camera/image_raw",
                 f"_fps:={frames.fps}", log="node.log")
    echo = start("rostopic", "echo", "/lc/loops", log="loops.yaml")
    wait_for("the echo to subscribe", lambda: "Subscribers: \n * /rostopic" in ros("rostopic", "info", "/lc/loops").stdout)
    played = ros("rosbag", "play", "-q", "-r", "4", "--wait-for-subscribers", "--topics", "/camera/image_raw",
                 "--", str(drive_bag), timeout=GUARD_S * 2)
    assert played.returncode == 0, played.stderr

    def status():
        shown = ros("rostopic", "echo", "-n", "1", "/lc/status")
        return shown.returncode == 0 and yaml.safe_load(yaml.safe_load(shown.stdout.split("---")[0])["data"])

    done = wait_for("the node to process every frame", lambda: (s := status()) and s["frames"] == len(frames) and s)
    assert node.poll() is None, (tmp_path / "node.log").read_text()
    wait_for("every loop to be echoed", lambda: len(echoed(tmp_path / "loops.yaml")) == done["loops"])
    stop(echo)
    loops = echoed(tmp_path / "loops.yaml")
    rows = [[] for _ in range(len(frames))]
    for loop in loops:
        rows[loop["query"]] = [loop["match"]]
        assert loop["query_stamp"] == pytest.approx(frames[loop["query"]].timestamp, abs=1e-6)
        assert loop["match_stamp"] == pytest.approx(frames[loop["match"]].timestamp, abs=1e-6)
    assert rows == expected
