"""The ROS 2 graph as real processes over real DDS (this run's own ROS_DOMAIN_ID, see conftest)."""

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml
from mcap_ros2.reader import read_ros2_messages

from vital import bags
from vital import lab_messages as lm
from vital import topics as t
from vital.bringup import BringupConfig, Graph

H, W = 24, 32  # small camera images keep the graph light on two cores


def node(module, *params, **kwargs):
    args = [sys.executable, "-m", f"vital_nodes.{module}", "--ros-args"]
    for p in params:
        args += ["-p", p]
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **kwargs)


def monitor(tmp_path, topics, duration):
    out = tmp_path / f"monitor_{time.monotonic_ns()}.json"
    quoted = ",".join(f"'{x}'" for x in topics)
    proc = node("monitor_node", f"topics:=[{quoted}]", f"duration:={float(duration)}", f"out:={out}")
    return proc, out


def wait_for(predicate, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Bring up sim + cameras + GelSight + scripted teleop + recorder; record a few seconds; stop."""
    root = tmp_path_factory.mktemp("bags")
    cfg = BringupConfig(task="usb_plug", record=True, out=str(root), height=H, width=W, camera_processes=1)
    with Graph(cfg) as graph:
        wait_for(lambda: list(root.glob("usb_plug/episode_0000/*.mcap")), 60, "the recorder to start an episode")
        time.sleep(4.0)
        assert not graph.failed()
    # SIGINT stopped the recorder mid-episode: it closes the episode as "unknown" on the way out
    return root / "usb_plug" / "episode_0000"


def test_recorded_bag_opens_with_both_readers(recorded):
    meta = yaml.safe_load((recorded / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["custom_data"]["task"] == "usb_plug"
    assert {"seed", "pad", "operator", "success"} <= set(meta["custom_data"])
    counts = {x["topic_metadata"]["name"]: x["message_count"] for x in meta["topics_with_message_count"]}
    types = {x["topic_metadata"]["name"]: x["topic_metadata"]["type"] for x in meta["topics_with_message_count"]}
    assert set(counts) == set(t.RECORDED_TOPICS)
    assert types == {topic: t.TYPES[topic] for topic in t.RECORDED_TOPICS}
    seconds = meta["duration"]["nanoseconds"] / 1e9
    assert seconds > 3
    for topic, count in counts.items():  # ~10 Hz on every topic
        assert abs(count - 10 * seconds) <= 0.15 * 10 * seconds + 2, (topic, count, seconds)

    shapes = {}
    for topic, _, message in bags.read_messages(recorded, [t.TACTILE_STRAIN, t.camera_compressed("front")]):
        from vital import messages as msg

        array = msg.image_to_array(message) if topic == t.TACTILE_STRAIN else msg.compressed_to_array(message)
        shapes[topic] = (array.shape, array.dtype)
    assert shapes[t.TACTILE_STRAIN] == ((240, 320, 3), np.float32)
    assert shapes[t.camera_compressed("front")] == ((H, W, 3), np.uint8)
    decoded = list(read_ros2_messages(str(recorded / meta["relative_file_paths"][0])))
    assert len(decoded) == meta["message_count"]
    info = next(d.ros_msg for d in decoded if d.channel.topic == t.camera_info("wrist"))
    assert (info.height, info.width, info.distortion_model) == (H, W, "plumb_bob")


def test_replay_keeps_the_recorded_spacing(recorded, tmp_path):
    probe, out = monitor(tmp_path, [t.JOINT_STATES, t.TACTILE_STRAIN], duration=12)
    time.sleep(2.0)  # let the monitor join the graph
    replay = node("replay_node", f"bag:={recorded}", f"topics:=['{t.JOINT_STATES}','{t.TACTILE_STRAIN}']")
    assert replay.wait(30) == 0, replay.stdout.read()
    probe.send_signal(signal.SIGINT)
    probe.wait(10)
    seen = json.loads(out.read_text())
    recorded_ns = [ns for _, ns, _ in bags.read_raw_messages(recorded, [t.JOINT_STATES])]
    received = [m["received_ns"] for m in seen[t.JOINT_STATES]]
    assert len(received) == len(recorded_ns) and len(seen[t.TACTILE_STRAIN]) > 0
    gaps_recorded, gaps_received = np.diff(recorded_ns) / 1e9, np.diff(received) / 1e9
    # the spacing, not the wall clock: replayed gaps follow the recorded ones to within scheduling jitter
    assert np.median(np.abs(gaps_received - gaps_recorded)) < 0.02


def test_bad_goals_are_rejected_or_clamped_and_the_sim_runs_on(tmp_path):
    goals = tmp_path / "goals" / "episode_0000"
    writer = bags.EpisodeWriter(goals, {"task": "cube_stack"})
    for i, goal in enumerate([[0.5, 0.0, float("nan"), 0.04], [5.0, -3.0, 2.0, 0.04]] * 3):
        for topic, data in lm.goal_messages(i, goal):
            writer.write(topic, i * 300_000_000, data)
    writer.close()
    sim = node("sim_node", "task:=cube_stack")
    probe, out = monitor(tmp_path, [t.EE_POSE], duration=8)
    time.sleep(2.0)
    replay = node("replay_node", f"bag:={goals}", "mode:=goals")
    assert replay.wait(30) == 0
    assert probe.wait(30) == 0
    assert sim.poll() is None  # still running
    sim.send_signal(signal.SIGINT)
    log = sim.communicate(timeout=10)[0]
    assert sim.returncode == 0, log
    assert "goal rejected, holding the last one: goal must be finite" in log
    assert "outside the workspace, clamped to" in log
    poses = json.loads(out.read_text())[t.EE_POSE]
    assert len(poses) > 30 and all(np.all(np.isfinite(p["position"])) for p in poses)


def test_unknown_task_fails_at_start_up_naming_the_valid_ones():
    sim = node("sim_node", "task:=nope")
    log = sim.communicate(timeout=30)[0]
    assert sim.returncode == 2
    assert "unknown task 'nope'; valid tasks: usb_plug, rect_stack, cube_stack" in log
