"""Episode bags: both readers open them, metadata v9 is complete, cut bags recover, a full disk."""

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap_ros2.reader import read_ros2_messages

from vital.io import bags
from vital.io import lab_messages as lm
from vital.io import messages as msg
from vital.io import topics as t

V9_FIELDS = {"version", "storage_identifier", "duration", "starting_time", "message_count",
             "topics_with_message_count", "compression_format", "compression_mode", "relative_file_paths",
             "files", "custom_data", "ros_distro"}


def write_steps(writer, steps, first=0, tactile=True):
    rng = np.random.default_rng(first)
    for i in range(first, first + steps):
        ns = 1_700_000_000_000_000_000 + i * 100_000_000
        obs = {"joint_pos": np.zeros(7), "joint_vel": np.zeros(7), "joint_effort": np.zeros(7),
               "ee_pos": np.array([0.5, 0.0, 0.2]), "ee_quat": np.array([0.0, 1.0, 0.0, 0.0]),
               "finger_pos": np.array([0.04, 0.04]), "finger_vel": np.zeros(2), "gripper_width": 0.08}
        pairs = lm.state_messages(ns, obs) + lm.goal_messages(ns, [0.5, 0.0, 0.2, 0.04])
        pairs += lm.camera_messages(ns, "top", rng.integers(0, 255, (24, 32, 3), dtype=np.uint8), np.eye(3), raw=False)
        if tactile:
            pairs += lm.tactile_messages(ns, rng.normal(size=(240, 320, 3)).astype(np.float32))
        for topic, data in pairs:
            writer.write(topic, ns, data)


def test_round_trip_with_both_readers(tmp_path):
    writer = bags.EpisodeWriter(bags.episode_dir(tmp_path, "usb_plug"),
                                {"task": "usb_plug", "seed": 3, "operator": "scripted", "pad": "train"})
    write_steps(writer, 12)
    path = writer.close(success=True)
    assert path == tmp_path / "usb_plug" / "episode_0000"
    assert bags.episode_dir(tmp_path, "usb_plug").name == "episode_0001"
    assert sorted(os.listdir(path)) == ["episode_0000.mcap", "metadata.yaml"]

    meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert set(meta) == V9_FIELDS and meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    assert meta["custom_data"] == {"task": "usb_plug", "seed": "3", "operator": "scripted", "pad": "train",
                                   "success": "True"}
    assert meta["ros_distro"] == "jazzy" and meta["duration"]["nanoseconds"] == 11 * 100_000_000
    counts = {x["topic_metadata"]["name"]: x["message_count"] for x in meta["topics_with_message_count"]}
    assert counts[t.TACTILE_STRAIN] == 12 and counts[t.camera_compressed("top")] == 12
    assert t.OBJECT_POSES not in counts  # a bag without the sim-only topic (as a real robot's) is a whole bag
    for x in meta["topics_with_message_count"]:
        assert x["topic_metadata"]["type_description_hash"].startswith("RIHS01_")
        assert x["topic_metadata"]["offered_qos_profiles"][0]["reliability"] == "reliable"

    tactile = [m for topic, _, m in bags.read_messages(path, [t.TACTILE_STRAIN])]
    assert msg.image_to_array(tactile[0]).shape == (240, 320, 3)
    decoded = list(read_ros2_messages(str(path / "episode_0000.mcap")))
    assert len(decoded) == meta["message_count"]
    jpeg = next(d.ros_msg for d in decoded if d.channel.topic == t.camera_compressed("top"))
    assert jpeg.format.startswith("rgb8; jpeg")
    with open(path / "episode_0000.mcap", "rb") as f:
        from mcap.reader import make_reader

        summary = make_reader(f).get_summary()
    assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}


def test_tactile_map_is_stored_losslessly(tmp_path):
    tactile = np.random.default_rng(1).normal(size=(240, 320, 3)).astype(np.float32)
    writer = bags.EpisodeWriter(tmp_path / "episode_0000", {"task": "usb_plug"})
    for topic, data in lm.tactile_messages(5, tactile):
        writer.write(topic, 5, data)
    writer.close()
    (_, _, stored), = bags.read_messages(tmp_path / "episode_0000")
    assert stored.encoding == "32FC3" and np.array_equal(msg.image_to_array(stored), tactile)


WRITER_SCRIPT = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    sys.path.insert(0, {tests!r})
    from test_bags import write_steps
    from vital.io import bags
    writer = bags.EpisodeWriter(Path({path!r}), {{"task": "usb_plug", "seed": 9}})
    write_steps(writer, 35, tactile=False)
    print("written", flush=True)
    time.sleep(60)
""")


def test_kill_9_mid_episode_is_detected_and_recovered(tmp_path):
    finished = bags.EpisodeWriter(tmp_path / "usb_plug" / "episode_0000", {"task": "usb_plug"})
    write_steps(finished, 5, tactile=False)
    finished.close(success=False)
    cut = tmp_path / "usb_plug" / "episode_0001"
    script = WRITER_SCRIPT.format(tests=str(Path(__file__).parent), path=str(cut))
    writer = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert writer.stdout.readline().strip() == "written"
    writer.send_signal(signal.SIGKILL)
    writer.wait()

    assert bags.scan(tmp_path) == {"finished": [tmp_path / "usb_plug" / "episode_0000"], "unfinished": [cut]}
    with pytest.raises(bags.IncompleteEpisode, match="episode_0001 has no metadata.yaml"):
        list(bags.read_messages(cut))
    bags.recover(cut)
    meta = bags.read_metadata(cut)
    assert meta["custom_data"] == {"task": "usb_plug", "seed": "9", "success": "unknown", "recovered": "true"}
    # chunks end every second of recorded time: of 3.5 s only the open last chunk is lost
    assert 30 * 7 <= meta["message_count"] < 35 * 7  # 7 messages a step
    assert bags.read_metadata(tmp_path / "usb_plug" / "episode_0000")["message_count"] == 5 * 7
    assert bags.scan(tmp_path)["unfinished"] == []


def test_full_disk_ends_the_episode_and_keeps_finished_ones(tiny_disk):
    first = bags.EpisodeWriter(tiny_disk / "usb_plug" / "episode_0000", {"task": "usb_plug"})
    write_steps(first, 1)
    first.close(success=True)
    second = bags.EpisodeWriter(tiny_disk / "usb_plug" / "episode_0001", {"task": "usb_plug"})
    with pytest.raises(OSError, match="No space left"):
        write_steps(second, 30)
        second.close()
    second.abort()
    assert bags.read_metadata(tiny_disk / "usb_plug" / "episode_0000")["message_count"] == 8
    assert len(list(bags.read_messages(tiny_disk / "usb_plug" / "episode_0000"))) == 8
    assert bags.scan(tiny_disk)["unfinished"] == [tiny_disk / "usb_plug" / "episode_0001"]


def test_unknown_topic_is_named(tmp_path):
    writer = bags.EpisodeWriter(tmp_path / "episode_0000", {})
    with pytest.raises(ValueError, match="unknown topic '/nope'"):
        writer.write("/nope", 0, b"")


def test_collect_writes_the_same_layout(tmp_path):
    from vital.io.collect import collect

    results = collect("cube_stack", 1, tmp_path, first_seed=0, height=24, width=32, progress=False)
    meta = bags.read_metadata(results[0]["path"])
    assert meta["custom_data"]["operator"] == "scripted" and meta["custom_data"]["success"] in ("True", "False")
    steps = int(meta["custom_data"]["steps"])
    counts = {x["topic_metadata"]["name"]: x["message_count"] for x in meta["topics_with_message_count"]}
    assert set(counts) == set(t.RECORDED_TOPICS) and t.OBJECT_POSES in t.RECORDED_TOPICS
    for topic in t.RECORDED_TOPICS:
        assert counts[topic] == (1 if topic in t.LATCHED_TOPICS else steps), topic
    assert {t.TF, t.TF_STATIC, t.ROBOT_DESCRIPTION, t.TACTILE_PREVIEW} <= set(t.RECORDED_TOPICS)
    qos = {x["topic_metadata"]["name"]: x["topic_metadata"]["offered_qos_profiles"][0]
           for x in meta["topics_with_message_count"]}
    assert qos[t.TF_STATIC]["durability"] == "transient_local"  # `ros2 bag play` latches it again
    assert json.loads(json.dumps(meta))  # plain data

    lean = collect("cube_stack", 1, tmp_path / "lean", first_seed=0, height=24, width=32, progress=False,
                   tactile_preview=False)
    counts = {x["topic_metadata"]["name"]: x["message_count"]
              for x in bags.read_metadata(lean[0]["path"])["topics_with_message_count"]}
    assert t.TACTILE_PREVIEW not in counts and counts[t.TACTILE_STRAIN] == steps


def test_collect_in_processes_gives_one_process_episodes_in_seed_order(tmp_path):
    """Seeds 8-10 shared by two processes land as episode_0000..0002 in seed order, message for
    message the episodes one process records, with no staging folder left behind."""
    from vital.io.collect import collect

    kwargs = dict(first_seed=8, height=24, width=32, progress=False, cameras=("wrist",))  # "10" < "8" as text
    alone = collect("cube_stack", 3, tmp_path / "alone", **kwargs)
    shared = collect("cube_stack", 3, tmp_path / "shared", workers=2, **kwargs)
    assert [r["seed"] for r in shared] == [8, 9, 10] == [r["seed"] for r in alone]
    folder = tmp_path / "shared" / "cube_stack"
    assert [Path(r["path"]) for r in shared] == [folder / f"episode_{i:04d}" for i in range(3)]
    assert sorted(p.name for p in (tmp_path / "shared").iterdir()) == ["cube_stack"]
    for a, b in zip(alone, shared):
        assert bags.read_metadata(b["path"])["custom_data"] == bags.read_metadata(a["path"])["custom_data"]
        assert _poses(b["path"]) == _poses(a["path"]) and len(_poses(a["path"])) > 10


def _poses(path) -> list[tuple]:
    """The EE and goal positions an episode recorded, in order (stamps differ between runs)."""
    return [(topic, *np.round(msg.pose_position(m), 9)) for topic, _, m in bags.read_messages(path, [t.EE_POSE, t.GOAL_POSE])]


def test_sim_bags_hold_the_object_poses_every_step(small_bags):
    """/sim/object_poses in a `vital collect` bag: one PoseArray per step, stamped with the step, in
    the world frame, the task's objects in the documented order, as both independent readers see it."""
    from rosbags.highlevel import AnyReader

    assert t.OBJECT_POSES in t.SIM_ONLY_TOPICS and t.TYPES[t.OBJECT_POSES] == "geometry_msgs/msg/PoseArray"
    path = sorted((small_bags / "usb_plug").glob("episode_*"))[0]
    meta = bags.read_metadata(path)
    assert meta["custom_data"]["objects"] == "plug,plug_tip,target_port,holder" == ",".join(t.OBJECT_NAMES["usb_plug"])
    steps = int(meta["custom_data"]["steps"])
    with AnyReader([path], default_typestore=msg.TYPESTORE) as reader:
        (connection,) = [c for c in reader.connections if c.topic == t.OBJECT_POSES]
        assert connection.msgtype == "geometry_msgs/msg/PoseArray"
        by_rosbags = [(log_ns, reader.deserialize(data, connection.msgtype))
                      for _, log_ns, data in reader.messages(connections=[connection])]
        ee = [c for c in reader.connections if c.topic == t.EE_POSE]
        ee_stamps = [msg.stamp_ns(reader.deserialize(data, c.msgtype).header) for c, _, data in reader.messages(ee)]
    by_mcap = [m.ros_msg for m in read_ros2_messages(str(next(path.glob("*.mcap"))), topics=[t.OBJECT_POSES])]
    assert len(by_rosbags) == len(by_mcap) == steps
    assert [msg.stamp_ns(m.header) for _, m in by_rosbags] == [log for log, _ in by_rosbags] == ee_stamps
    for (_, a), b in zip(by_rosbags, by_mcap):
        assert a.header.frame_id == b.header.frame_id == t.WORLD_FRAME and len(a.poses) == len(b.poses) == 4
        assert np.array_equal(msg.pose_array_to_array(a), msg.pose_array_to_array(b))
    first = msg.pose_array_to_array(by_rosbags[0][1])
    np.testing.assert_allclose(np.linalg.norm(first[:, 3:], axis=1), 1.0, atol=1e-6)  # unit quaternions
    np.testing.assert_array_equal(first[1:, 3:], [[1.0, 0.0, 0.0, 0.0]] * 3)  # points: identity orientation


def test_object_layout_covers_every_task_pose():
    """OBJECT_NAMES names every pose of each task's privileged state, and only poses and points."""
    from sim_bridge import TASKS, Lab, LabConfig

    assert set(t.OBJECT_NAMES) == set(TASKS)
    with Lab(LabConfig(render=False, tactile=False)) as lab:
        for task in TASKS:
            lab.reset(task, 0)
            objects = lab.privileged_state()["objects"]
            poses = {name for name, value in objects.items() if np.shape(value) == (7,)}
            assert poses <= set(t.OBJECT_NAMES[task]) <= set(objects), task
            array = lm.object_array(task, objects)
            assert array.shape == (len(t.OBJECT_NAMES[task]), 7)
            topic, data = lm.object_poses_message(5, task, objects)
            decoded = msg.deserialize(data, t.TYPES[topic])
            assert msg.stamp_ns(decoded.header) == 5 and decoded.header.frame_id == t.WORLD_FRAME
            np.testing.assert_array_equal(msg.pose_array_to_array(decoded), array)
            for name, row in zip(t.OBJECT_NAMES[task], array):
                np.testing.assert_array_equal(row[:len(objects[name])], objects[name])
    with pytest.raises(ValueError, match="no object layout for task 'nope'"):
        lm.object_array("nope", {})


def test_a_stacking_demo_goes_on_past_the_success_with_the_hand_open(tmp_path):
    """Stacking succeeds only once the hand lets go: the demo must show the opening for more than
    its last frame, or a policy never learns to let go."""
    from sim_bridge.tasks.stacking import CubeStack
    from vital.io.collect import collect
    from vital.data.dataset import Preprocessing, load_episodes

    (result,) = collect("cube_stack", 1, tmp_path, first_seed=0, height=24, width=32, progress=False)
    facts = bags.read_metadata(result["path"])["custom_data"]
    tail = CubeStack.record_after_success
    assert facts["success"] == "True" and tail > 0
    assert int(facts["steps"]) == int(facts["outcome_step"]) + tail
    prep = Preprocessing(cameras=("wrist",), image_size=(24, 32), tactile=False)
    (episode,) = load_episodes(tmp_path / "cube_stack", prep, tmp_path / "cache")
    assert len(episode) == int(facts["steps"])
    assert (episode.goal[-tail:, 3] > 0.01).all()  # the goal is open
    assert episode.state[-1, 3] > episode.state[int(facts["outcome_step"]) - 1, 3] + 0.01  # and so is the hand


def test_demo_goal_extent_spans_every_goal_sent(small_bags, tmp_path):
    """`vital bench workspace --bags`: the box of the demos' goals, checked with the mcap reader."""
    from vital.bench.lab import demo_goal_extent

    extent = demo_goal_extent(small_bags)
    goals = np.array([[m.ros_msg.pose.position.x, m.ros_msg.pose.position.y, m.ros_msg.pose.position.z]
                      for mcap_file in sorted(small_bags.glob("**/*.mcap"))
                      for m in read_ros2_messages(str(mcap_file), topics=[t.GOAL_POSE])])
    assert extent["episodes"] == 3 and extent["goals"] == len(goals) > 0
    np.testing.assert_allclose(extent["low"], goals.min(axis=0), atol=1e-4)
    np.testing.assert_allclose(extent["high"], goals.max(axis=0), atol=1e-4)
    with pytest.raises(ValueError, match="no finished episode bags"):
        demo_goal_extent(tmp_path)


def test_a_bad_workspace_corner_is_one_line_error(capsys):
    from vital.cli import main

    with pytest.raises(SystemExit):
        main(["bench", "workspace", "--high", "0.6,nan,0.4"])
    assert "expected x,y,z in metres, got '0.6,nan,0.4'" in capsys.readouterr().err


def test_state_is_the_true_state_and_goals_are_stamped(small_bags):
    """The EE pose carries the TCP's orientation, joint states their velocities and motor torques,
    and the gripper goal a header stamped like the pose goal it goes with."""
    from sim_bridge import Lab, LabConfig

    episode = sorted((small_bags / "usb_plug").glob("episode_*"))[0]
    poses = [m for _, _, m in bags.read_messages(episode, [t.EE_POSE])]
    joints = [m for _, _, m in bags.read_messages(episode, [t.JOINT_STATES])]
    fingers = [m for _, _, m in bags.read_messages(episode, [t.GRIPPER_STATES])]
    with Lab(LabConfig(render=False, tactile=False)) as lab:
        first = lab.reset("usb_plug", int(bags.read_metadata(episode)["custom_data"]["seed"]))
    q = poses[0].pose.orientation
    np.testing.assert_allclose([q.w, q.x, q.y, q.z], first["ee_quat"], atol=1e-9)
    quats = np.array([[m.pose.orientation.w, m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z]
                      for m in poses])
    np.testing.assert_allclose(np.linalg.norm(quats, axis=1), 1.0, atol=1e-9)
    assert np.ptp(quats, axis=0).max() > 1e-4  # the real orientation, which the controller only holds near down
    assert all(len(m.velocity) == len(m.effort) == 7 for m in joints)
    assert np.abs([m.velocity for m in joints]).max() > 0.01 and np.abs([m.effort for m in joints]).max() > 1.0
    assert all(len(m.velocity) == 2 for m in fingers)
    np.testing.assert_allclose(np.sum(fingers[0].position), first["gripper_width"], atol=1e-12)

    goal_poses = [msg.stamp_ns(m.header) for _, _, m in bags.read_messages(episode, [t.GOAL_POSE])]
    widths = [m for _, _, m in bags.read_messages(episode, [t.GOAL_WIDTH])]
    assert [msg.stamp_ns(m.header) for m in widths] == goal_poses
    assert all(m.header.frame_id == t.BASE_FRAME and tuple(m.name) == t.FINGER_NAMES for m in widths)
    width = [lm.width_from_goal(m) for m in widths]
    assert min(width) < 0.01 < max(width)  # the fingers close on the plug in the episode


def test_a_malformed_gripper_goal_is_named():
    bad = msg.deserialize(msg.joint_state(0, ["panda_finger_joint1"], [0.02]), t.TYPES[t.GOAL_WIDTH])
    with pytest.raises(ValueError, match="a gripper goal names panda_finger_joint1, panda_finger_joint2"):
        lm.width_from_goal(bad)


def test_the_recorder_gives_the_memory_an_episode_freed_back_to_the_os():
    """glibc keeps freed heap pages in a fragmented heap (the soak's recorder crept up 11% in 30 min);
    ``return_freed_memory``, run after each saved episode, hands them back."""
    import gc

    from vital.io.recording import return_freed_memory

    def rss_mb() -> float:
        return int(Path("/proc/self/statm").read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6

    chunks = [bytes(4000) for _ in range(50_000)]  # ~200 MB of malloc'd chunks, like an episode's buffers
    survivors = chunks[::50]  # one kept in 50 pins the heap: glibc cannot shrink it from the top
    del chunks
    gc.collect()
    before = rss_mb()
    return_freed_memory()
    after = rss_mb()
    assert len(survivors) == 1000 and before - after > 100, (before, after)
