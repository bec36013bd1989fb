"""The ROS 2 graph as real processes over real DDS (this run's own ROS_DOMAIN_ID, see conftest)."""

import json
import shutil
import signal
import ssl
import subprocess
import sys
import threading
import time
import urllib.request

import numpy as np
import pytest
import yaml
from mcap_ros2.reader import read_ros2_messages

from sim_bridge.cameras import CAMERA_NAMES
from sim_bridge.tasks.stacking import CubeStack
from vital.io import bags
from vital.io import lab_messages as lm
from vital.io import messages as msg
from vital.io import topics as t
from vital_nodes.bringup import BringupConfig, Graph, node_specs

from ros_procs import (assert_teleoperated_episode, call, communicate_group, monitor, node, start, stop, wait_for,
                        wait_matched)

H, W = 24, 32  # small camera images keep the graph light on two cores


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Bring up sim + cameras + GelSight + scripted teleop + recorder; record a few seconds; stop."""
    root = tmp_path_factory.mktemp("bags")
    cfg = BringupConfig(task="usb_plug", record=True, out=str(root), height=H, width=W, camera_processes=1)
    with Graph(cfg) as graph:
        wait_for(lambda: list(root.glob("usb_plug/episode_0000/*.mcap")), 60, "the recorder to start an episode")
        time.sleep(4.0)
        assert not graph.failed()
    assert graph.killed == []  # every node exited within 5 s of its SIGINT
    # SIGINT stopped the recorder mid-episode: it closes the episode as "unknown" on the way out
    return root / "usb_plug" / "episode_0000"


@pytest.mark.parametrize("how", ["ctrl-c", "sigterm", "ctrl-c, started with SIGINT ignored"])
def test_vital_bringup_stops_every_node_and_closes_the_recording(tmp_path, how):
    """Ctrl-C in a terminal (SIGINT to the whole process group) or SIGTERM to `vital bringup` alone:
    every node exits within its 5 s (else bringup kills it and exits 1), bringup exits 0 itself, and
    the episode being recorded is closed, complete, as of unknown outcome. Also when bringup was
    started with SIGINT ignored, as a script's background job is: Python then keeps SIG_IGN, and
    bringup used to outlive its nodes for good."""
    import os

    ignore = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if "ignored" in how else None
    bringup = start([sys.executable, "-m", "vital_nodes.cli", "bringup", "--task", "usb_plug", "--record",
                     "--out", str(tmp_path), "--height", str(H), "--width", str(W), "--camera-processes", "1"],
                    start_new_session=True, preexec_fn=ignore)
    episode = tmp_path / "usb_plug" / "episode_0000"
    wait_for(lambda: bags.salvageable(episode) > 0 if episode.is_dir() else False, 90, "bringup to record")
    if how.startswith("ctrl-c"):
        os.killpg(bringup.pid, signal.SIGINT)
    else:
        bringup.send_signal(signal.SIGTERM)
    log = communicate_group(bringup, timeout=60)
    assert bringup.returncode == 0, log
    survivors = subprocess.run(["pgrep", "-g", str(bringup.pid)], capture_output=True, text=True).stdout.split()
    assert survivors == [], log  # no node outlived bringup
    assert bags.scan(tmp_path / "usb_plug")["unfinished"] == []
    assert bags.read_metadata(episode)["custom_data"]["success"] == "unknown"


def test_a_node_told_to_stop_while_it_imports_exits_0_without_a_traceback():
    """Ctrl-C in the second or more a node spends importing (numpy, MuJoCo, rclpy) is kept and
    acted on once the node starts (vital_nodes/__init__.py), not raised as KeyboardInterrupt from
    inside an import."""
    from pathlib import Path

    proc = subprocess.Popen([sys.executable, "-m", "vital_nodes.sim_node"], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    maps = Path(f"/proc/{proc.pid}/maps")
    deadline = time.monotonic() + 60
    while "_multiarray_umath" not in maps.read_text():  # numpy loads after vital_nodes/__init__.py has run
        assert time.monotonic() < deadline and proc.poll() is None, "sim_node never imported numpy"
        time.sleep(0.005)
    proc.send_signal(signal.SIGINT)
    out = proc.communicate(timeout=60)[0]
    assert proc.returncode == 0 and "Traceback" not in out and "KeyboardInterrupt" not in out, out


def test_a_burst_of_stop_signals_ends_a_node_cleanly(tmp_path):
    """Under `vital bringup` Ctrl-C reaches a node twice at once (from the terminal's process group
    and from bringup): the second signal's handler ran inside the first and waited for ever on the
    lock of the threading.Event the first was setting (recorder_node killed by bringup, stacks in
    docs/reliability.md). Here SIGINT and SIGTERM come as fast as they can be sent while the node
    spins, stops and spends a second releasing its own resources (a recorder closing its bag):
    the node exits 0, without a traceback."""
    script = tmp_path / "burst.py"
    script.write_text("""
import time
from vital_nodes import ros

class Spinning(ros.LabNode):
    def __init__(self):
        super().__init__("burst_of_signals")
        self.create_timer(0.05, lambda: print("spinning", flush=True))

    def destroy_node(self):
        time.sleep(1.0)
        print("own resources released", flush=True)
        super().destroy_node()

raise SystemExit(ros.run(Spinning))
""")
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: list[str] = [proc.stdout.readline()]
    assert lines[0].strip() == "spinning"
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
    reader.start()
    signals, sent, t0 = (signal.SIGINT, signal.SIGTERM), 0, time.monotonic()
    while "own resources released\n" not in lines and time.monotonic() - t0 < 20 and proc.poll() is None:
        proc.send_signal(signals[sent % 2])
        sent += 1
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    reader.join(10)
    out = "".join(lines)
    assert proc.returncode == 0 and "own resources released" in out, (sent, proc.returncode, out[-2000:])
    assert "Traceback" not in out and "Error" not in out, out[-2000:]


def test_bench_shutdown_cycles_each_node_it_is_given_and_times_every_stop():
    done = subprocess.run([sys.executable, "-m", "vital_nodes.cli", "bench", "shutdown", "--cycles", "2",
                           "--nodes", "sim_node", "monitor_node"], capture_output=True, text=True, timeout=300)
    report = json.loads(done.stdout)
    assert set(report) == {"sim_node", "monitor_node"}, report
    for name, cycled in report.items():
        assert cycled["cycles"] == 2 and sum(cycled["outcomes"].values()) == 2, (name, cycled)
        stopped = cycled["outcomes"].get("clean", 0) + cycled["outcomes"].get("ended by the teardown timer", 0)
        assert stopped == 2 and cycled["max_exit_s"] > 0, (name, cycled)  # every stop timed; none hung or failed
    assert done.returncode == (0 if all(n["outcomes"].get("clean") == 2 for n in report.values()) else 1), done.stderr


def test_bench_shutdown_graph_stops_the_whole_graph_at_once_and_reports_each_node():
    done = subprocess.run([sys.executable, "-m", "vital_nodes.cli", "bench", "shutdown", "--graph", "--cycles", "1"],
                          capture_output=True, text=True, timeout=300)
    report = json.loads(done.stdout)["graph"]
    assert report["cycles"] == 1 and sum(report["node_outcomes"].values()) == 5, report  # sim, cameras, gelsight, teleop, recorder
    assert done.returncode == (0 if report["clean_cycles"] == 1 else 1), done.stderr
    assert report["node_outcomes"].get("clean", 0) + report["node_outcomes"].get("ended by the teardown timer", 0) == 5, report


@pytest.mark.parametrize("posix_timers", [True, False], ids=["exit timer", "no POSIX timers"])
def test_a_node_whose_rclpy_teardown_hangs_ends_itself_once_its_own_resources_are_released(tmp_path, posix_timers):
    """rclpy's deletion of the DDS participant has blocked after SIGINT, in C with the GIL held
    (stacks in docs/reliability.md); LabNode then prints every thread's stack TEARDOWN_S later and
    ends the process with status 0, its own stop being complete. Here rclpy's teardown is made to
    block in C with the GIL held (a PyDLL call keeps it), so no Python thread could end it. Where
    timer_create fails, faulthandler's own exit ends it instead, with status 1 and a warning."""
    script = tmp_path / "stuck.py"
    script.write_text("""
import ctypes
import sys
import rclpy.node
from vital_nodes import ros

if sys.argv[1] == "False":
    class NoTimers:
        def timer_create(self, *args):
            return -1
    ros._LIBC = NoTimers()

rclpy.node.Node.destroy_node = lambda self: ctypes.PyDLL(None).sleep(3600)  # stuck in C, GIL held

class Released(ros.LabNode):
    def __init__(self):
        super().__init__("stuck_teardown")
        self.create_timer(0.2, lambda: ros.STOP.set())  # stop at once, as SIGINT would

    def destroy_node(self):
        print("own resources released", flush=True)
        super().destroy_node()

raise SystemExit(ros.run(Released))
""")
    started = time.monotonic()
    done = subprocess.run([sys.executable, str(script), str(posix_timers)], capture_output=True, text=True, timeout=60)
    assert done.returncode == (0 if posix_timers else 1), done.stderr
    assert ("teardown timer unavailable" in done.stderr) is not posix_timers, done.stderr
    assert "own resources released" in done.stdout
    assert "Timeout (0:00:03)!" in done.stderr and "destroy_node" in done.stderr  # the stacks, for the next one
    assert time.monotonic() - started < 40


def test_a_node_whose_teardown_does_not_hang_exits_0_after_the_watchdog_would_have_fired(tmp_path):
    """The teardown watchdog stands down once rclpy has shut down: a node that lingers after run()
    returns (atexit work, say) is not ended by it."""
    script = tmp_path / "lingers.py"
    script.write_text("""
import time
from vital_nodes import ros

class Quick(ros.LabNode):
    def __init__(self):
        super().__init__("quick_teardown")
        self.create_timer(0.2, lambda: ros.STOP.set())

code = ros.run(Quick)
time.sleep(ros.LabNode.TEARDOWN_S + 1.0)
print("still here", flush=True)
raise SystemExit(code)
""")
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and "still here" in done.stdout and "Timeout" not in done.stderr, done.stderr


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
    # what the recorder's readers matched too late to get (slow discovery on a loaded machine: seconds
    # of one sensor at the first episode's start, once) is reported, per topic, not silently missing
    early = json.loads(meta["custom_data"]["before_first"])
    for topic, count in counts.items():  # ~10 Hz on every topic; latched ones once, at the episode's start
        if topic in t.LATCHED_TOPICS:
            assert count == 1, (topic, count)
        else:
            sent = count + early.get(topic, 0)
            assert abs(sent - 10 * seconds) <= 0.15 * 10 * seconds + 2, (topic, count, early.get(topic), seconds)
    # the sim waited for the whole graph: each sensor has the frame of the first state recorded
    first_stamps = {}
    sensors = [topic for topic in (t.TACTILE_STRAIN, *map(t.camera_compressed, CAMERA_NAMES)) if not early.get(topic)]
    for topic, _, message in bags.read_messages(recorded, [t.JOINT_STATES, *sensors]):
        first_stamps.setdefault(topic, msg.stamp_ns(message.header))
    assert all(stamp <= first_stamps[t.JOINT_STATES] for stamp in first_stamps.values()), first_stamps

    shapes = {}
    for topic, _, message in bags.read_messages(recorded, [t.TACTILE_STRAIN, t.camera_compressed("front")]):
        array = msg.image_to_array(message) if topic == t.TACTILE_STRAIN else msg.compressed_to_array(message)
        shapes[topic] = (array.shape, array.dtype)
    assert shapes[t.TACTILE_STRAIN] == ((240, 320, 3), np.float32)
    assert shapes[t.camera_compressed("front")] == ((H, W, 3), np.uint8)
    decoded = list(read_ros2_messages(str(recorded / meta["relative_file_paths"][0])))
    assert len(decoded) == meta["message_count"]
    info = next(d.ros_msg for d in decoded if d.channel.topic == t.camera_info("wrist"))
    assert (info.height, info.width, info.distortion_model) == (H, W, "plumb_bob")

    # the sim-only object poses: recorded, one per sim state, stamped with it, the task's objects in order
    assert t.OBJECT_POSES in counts and meta["custom_data"]["objects"] == ",".join(t.OBJECT_NAMES["usb_plug"])
    poses = [d.ros_msg for d in decoded if d.channel.topic == t.OBJECT_POSES]
    assert all(len(m.poses) == 4 and m.header.frame_id == t.WORLD_FRAME for m in poses)
    state_stamps = {msg.stamp_ns(d.ros_msg.header) for d in decoded if d.channel.topic == t.EE_POSE}
    pose_stamps = [msg.stamp_ns(m.header) for m in poses]
    assert np.all(np.diff(pose_stamps) > 0)
    # stamped with the sim step (its EE pose's stamp); under load the recorder may miss a few at either end
    assert len(set(pose_stamps) & state_stamps) >= 0.85 * len(poses) - 2, (len(poses), len(state_stamps))


def test_replay_keeps_the_recorded_spacing(recorded, tmp_path):
    probe, out = monitor(tmp_path, [t.JOINT_STATES, t.TACTILE_STRAIN], duration=12)
    time.sleep(2.0)  # let the monitor join the graph
    replay = node("replay_node", f"bag:={recorded}", f"topics:=['{t.JOINT_STATES}','{t.TACTILE_STRAIN}']",
                  "wait_for_subscribers:=1")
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
    writer = bags.EpisodeWriter(goals, {"task": "cube_stack", "seed": 0})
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
    # refused on arrival (counted: vital_nodes.ros.BadInput), the last goal held
    assert f"{t.GOAL_POSE}: ignored a message: not finite (goal position: [0.5, 0.0, nan])" in log
    assert f"bad messages ignored: {t.GOAL_POSE} not finite: 3" in log
    assert "outside the workspace, clamped to" in log
    poses = json.loads(out.read_text())[t.EE_POSE]
    assert len(poses) > 30 and all(np.all(np.isfinite(p["position"])) for p in poses)


def test_a_sim_the_machine_stalled_takes_the_steps_it_missed_and_keeps_real_time(tmp_path):
    """Real time is a schedule: stopped for 0.6 s (as a busy machine may), sim_node then takes the 6
    steps it missed, so its step count keeps up with wall time (a 10 Hz timer alone drops them)."""
    sim = node("sim_node", "task:=usb_plug")
    probe, out = monitor(tmp_path, [t.GROUND_TRUTH], duration=8)
    wait_matched(out)
    time.sleep(3.0)
    sim.send_signal(signal.SIGSTOP)
    time.sleep(0.6)
    sim.send_signal(signal.SIGCONT)
    assert probe.wait(30) == 0
    stop(sim)
    truths = [json.loads(m["text"]) for m in json.loads(out.read_text())[t.GROUND_TRUTH]]
    stamps = np.array([truth["stamp_ns"] for truth in truths]) / 1e9
    assert len(truths) > 40 and np.diff(stamps).max() > 0.45  # the stall shows as a gap
    # A step is stamped when it is published, some time after it fell due: how late varies with the
    # machine's load, but the least late of a couple of seconds of steps is near the schedule. Steps
    # behind wall time before the stall and after it: the same, if the missed steps were taken.
    behind = stamps / 0.1 - np.array([truth["step"] for truth in truths])
    before, after = behind[stamps < stamps[0] + 2.0].min(), behind[stamps > stamps[-1] - 2.0].min()
    assert after - before < 3, (before, after)


def test_the_sim_holds_its_first_state_until_the_nodes_it_waits_for_subscribe(tmp_path):
    sim = node("sim_node", "task:=usb_plug", "wait_for_nodes:=['late_monitor']")
    early, early_out = monitor(tmp_path, [t.GROUND_TRUTH], duration=4)
    assert early.wait(30) == 0
    late, late_out = monitor(tmp_path, [t.GROUND_TRUTH], duration=3, name="late_monitor")
    assert late.wait(30) == 0
    log = stop(sim)[0]
    assert json.loads(early_out.read_text())[t.GROUND_TRUTH] == []  # subscribed, but not the node waited for
    steps = [json.loads(m["text"])["step"] for m in json.loads(late_out.read_text())[t.GROUND_TRUTH]]
    assert steps[:3] == [0, 1, 2]
    assert "waiting for late_monitor to subscribe" in log


def test_parameters_are_described_ranged_and_read_only_where_a_change_would_not_take_effect():
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import DescribeParameters, SetParameters

    sim = node("sim_node", "task:=cube_stack")
    described = call("/sim_node/describe_parameters", DescribeParameters,
                     DescribeParameters.Request(names=["seed", "real_time", "goal_timeout"]), check=False).descriptors
    seed, real_time, goal_timeout = described
    assert "seed of the episode" in seed.description and not seed.read_only
    assert (seed.integer_range[0].from_value, seed.integer_range[0].to_value) == (0, 2**31 - 1)
    assert real_time.read_only and goal_timeout.floating_point_range[0].from_value > 0
    request = SetParameters.Request(parameters=[Parameter(name="real_time", value=ParameterValue(
        type=ParameterType.PARAMETER_BOOL, bool_value=False))])
    (refused,) = call("/sim_node/set_parameters", SetParameters, request, check=False).results
    assert not refused.successful and "read-only" in refused.reason
    stop(sim)

    bad = node("sim_node", "seed:=-3")  # outside its range: one line at start-up, exit 2
    log = bad.communicate(timeout=30)[0]
    assert bad.returncode == 2 and "seed" in log and "Traceback" not in log, log


def test_unknown_task_fails_at_start_up_naming_the_valid_ones():
    sim = node("sim_node", "task:=nope")
    log = sim.communicate(timeout=30)[0]
    assert sim.returncode == 2
    assert "unknown task 'nope'; valid tasks: usb_plug, rect_stack, cube_stack" in log


STATE_AND_GOALS = (t.JOINT_STATES, t.EE_POSE, t.GRIPPER_STATES, t.GOAL_POSE, t.GOAL_WIDTH)


def topics_param(topics) -> str:
    return "topics:=[" + ",".join(f"'{x}'" for x in topics) + "]"


def press(teleop, keys: str) -> None:
    """Type ``keys`` into a keyboard teleop_node's stdin."""
    teleop.stdin.write(keys)
    teleop.stdin.flush()


def press_until(teleop, key: str, predicate, timeout: float, what: str) -> None:
    """Press ``key`` until ``predicate()``: an event sent before DDS matched the recorder is lost, and
    extra presses of start / stop only draw a warning from it."""
    def pressed() -> bool:
        if predicate():
            return True
        press(teleop, key)
        return False

    wait_for(pressed, timeout, what)


def test_two_labs_in_two_namespaces_on_one_domain_do_not_cross_talk(tmp_path):
    """A cube_stack lab under /lab1 and a usb_plug lab under /lab2 (sim, scripted teleop, recorder
    each, pushed into the namespace with __ns): each recorder records its own lab's episode only,
    under the root topic names."""
    labs = {"/lab1": "cube_stack", "/lab2": "usb_plug"}
    procs = []
    for ns, task in labs.items():
        out = tmp_path / ns.strip("/")
        procs += [node("recorder_node", f"out:={out}", topics_param([*STATE_AND_GOALS, t.OBJECT_POSES]), ns=ns),
                  node("teleop_node", "wait_for_nodes:=['recorder_node']", ns=ns),
                  node("sim_node", f"task:={task}", "wait_for_nodes:=['recorder_node','teleop_node']", ns=ns)]
    for ns, task in labs.items():
        wait_for(lambda: list((tmp_path / ns.strip("/")).glob(f"{task}/episode_0000/*.mcap")), 60,
                 f"the recorder in {ns} to start a {task} episode")
    time.sleep(4.0)
    stop(*procs)
    for ns, task in labs.items():
        episodes = sorted((tmp_path / ns.strip("/")).glob("*/episode_*"))
        assert episodes == [tmp_path / ns.strip("/") / task / "episode_0000"], (ns, episodes)
        meta = bags.read_metadata(episodes[0])
        assert meta["custom_data"]["task"] == task
        assert {x["topic_metadata"]["name"] for x in meta["topics_with_message_count"]} == {*STATE_AND_GOALS,
                                                                                            t.OBJECT_POSES}
        # only this lab's objects (cube_stack has 2, usb_plug 4), states and goals: none of the other's
        objects = {len(m.poses) for _, _, m in bags.read_messages(episodes[0], [t.OBJECT_POSES])}
        assert objects == {len(t.OBJECT_NAMES[task])}, (ns, objects)
        states = list(bags.read_messages(episodes[0], [t.JOINT_STATES]))
        goals = list(bags.read_messages(episodes[0], [t.GOAL_POSE]))
        assert len(states) > 20 and len(goals) < 1.5 * len(states), (len(goals), len(states))


def test_scripted_episode_through_dds_reaches_success_in_lockstep(tmp_path):
    """sim in lockstep with /clock + scripted teleop + recorder on sim time: a whole cube_stack episode,
    going on past the success until the hand has let go, as `vital collect`'s demos do."""
    recorder = node("recorder_node", f"out:={tmp_path}", "task:=cube_stack", "episodes:=1", "use_sim_time:=true",
                    topics_param(STATE_AND_GOALS))
    teleop = node("teleop_node", "wait_for_nodes:=['recorder_node']")
    sim = node("sim_node", "task:=cube_stack", "real_time:=false", "wait_for_nodes:=['recorder_node','teleop_node']")
    episode = tmp_path / "cube_stack" / "episode_0000"
    wait_for(lambda: bags.is_finished(episode), 90, "the recorder to finish the episode")
    sim_log = stop(sim, teleop, recorder)[0]
    assert "done after" in sim_log and "stacked" in sim_log, sim_log
    meta = bags.read_metadata(episode)
    assert meta["custom_data"]["success"] == "True" and meta["custom_data"]["seed"] == "0"
    states = [m for _, _, m in bags.read_messages(episode, [t.JOINT_STATES])]
    stamps = np.array([msg.stamp_ns(m.header) for m in states])
    assert len(states) > 50 and np.all(np.diff(stamps) == 100_000_000)  # one state per 100 ms sim step
    widths = np.array([lm.width_from_goal(m) for _, _, m in bags.read_messages(episode, [t.GOAL_WIDTH])])
    last_closed = np.flatnonzero(widths < 0.01)[-1]  # grasped, then let go for the task's tail and more
    assert len(widths) - 1 - last_closed > CubeStack.record_after_success, widths[last_closed:]


def test_bringup_has_a_recorded_scripted_teleop_wait_for_the_recorder_and_the_sim_wait_for_both():
    specs = node_specs(BringupConfig(task="usb_plug", record=True))
    assert specs["teleop"].params["wait_for_nodes"] == ["recorder_node"]
    assert {"recorder_node", "teleop_node"} <= set(specs["sim"].params["wait_for_nodes"])
    assert "wait_for_nodes" not in node_specs(BringupConfig(task="usb_plug"))["teleop"].params  # no recorder
    assert "wait_for_nodes" not in node_specs(BringupConfig(task="usb_plug", record=True, operator="vr"))["teleop"].params


def test_a_recorder_started_last_records_the_scripted_episode_from_its_first_state(tmp_path):
    """The scripted teleop follows the sim only once the recorder subscribes to its episode events,
    and the sim, waiting for teleop_node, holds its first state until then: the "start" pressed on
    that state reaches a recorder however late it was discovered (an event sent earlier is lost)."""
    teleop = node("teleop_node", "wait_for_nodes:=['recorder_node']")
    sim = node("sim_node", "task:=cube_stack", "real_time:=false", "wait_for_nodes:=['recorder_node','teleop_node']")
    time.sleep(5.0)  # both up and discovered, the recorder not started yet
    recorder = node("recorder_node", f"out:={tmp_path}", "task:=cube_stack", "use_sim_time:=true",
                    topics_param([*STATE_AND_GOALS, t.GROUND_TRUTH]))
    episode = tmp_path / "cube_stack" / "episode_0000"
    wait_for(lambda: list(episode.glob("*.mcap")), 60, "the recorder to start the episode")
    time.sleep(3.0)
    teleop_log = stop(teleop, sim, recorder)[0]
    waiting = teleop_log.find("waiting for recorder_node to subscribe to /teleop/episode_event")
    assert -1 < waiting < teleop_log.find("following the sim"), teleop_log
    # from the first state on (the one that "start" answered may come just before it), none missing
    steps = [json.loads(m.data)["step"] for _, _, m in bags.read_messages(episode, [t.GROUND_TRUTH])]
    assert steps[0] <= 1 and steps == list(range(steps[0], steps[0] + len(steps))), steps[:10]


def test_a_node_waiting_for_a_recorder_waits_until_the_recorders_status_names_it_a_source(tmp_path):
    """Seen subscribed is not enough: the recorder's side of discovery can lag seconds behind, and what
    its readers have not matched they never get (CI once lost the episode's first 18 steps so). The
    recorder's latched status names the publishers it has discovered; a node waiting for it is done
    once named there for each of its topics the recorder records, and a node it does not name is not."""
    from vital_nodes.ros import SpunNode, SubscriberWait, raw_publisher

    recorder = node("recorder_node", f"out:={tmp_path}", topics_param([t.GOAL_POSE, t.GOAL_WIDTH]))
    source, bystander = SpunNode("goal_source"), SpunNode("bystander")
    try:
        publishers = [raw_publisher(source.node, topic) for topic in (t.GOAL_POSE, t.GOAL_WIDTH)]
        wait = SubscriberWait(source.node, ["recorder_node"], publishers)
        # the bystander sees the recorder subscribed to these topics as well, but publishes neither
        unnamed = SubscriberWait(bystander.node, ["recorder_node"], publishers)
        wait_for(lambda: not wait.update(), 60, "the recorder's status to name goal_source as a source")
        wait_for(lambda: "recorder_node" in unnamed.sources and all(
            "recorder_node" in {info.node_name for info in bystander.node.get_subscriptions_info_by_topic(topic)}
            for topic in (t.GOAL_POSE, t.GOAL_WIDTH)), 60, "the bystander to see the recorder and its status")
        assert unnamed.update() == {"recorder_node"}
        assert unnamed.sources["recorder_node"][t.GOAL_POSE] == ["/goal_source"]
    finally:
        source.close()
        bystander.close()
    stop(recorder)


def test_goals_replay_resets_the_sim_and_re_executes_the_episode(tmp_path):
    from vital.io.collect import collect

    (result,) = collect("cube_stack", 1, tmp_path, first_seed=0, height=H, width=W, progress=False)
    assert result["success"]
    # the wrong episode on purpose; a long goal_timeout, so that no step holds for want of a goal under load
    sim = node("sim_node", "task:=usb_plug", "seed:=7", "real_time:=false", "goal_timeout:=10.0")
    sim_lines: list[str] = []
    reader = threading.Thread(target=lambda: sim_lines.extend(iter(sim.stdout.readline, "")), daemon=True)
    reader.start()
    replay = node("replay_node", f"bag:={result['path']}", "mode:=goals", "rate:=4.0")
    assert replay.wait(90) == 0, replay.stdout.read()
    assert "reset to cube_stack seed 0" in replay.stdout.read()
    # the goals are queued in DDS (depth 100): a loaded sim may still be stepping through them
    wait_for(lambda: any("episode 0 done after" in line for line in sim_lines), 60, "the sim to finish the episode")
    sim.send_signal(signal.SIGINT)
    assert sim.wait(15) == 0
    reader.join(10)
    sim_log = "".join(sim_lines)
    # lockstep: one step per recorded goal, so the re-execution succeeds where the recording did and
    # goes on as long as the recording went on past its success
    assert result["steps"] > result["outcome_step"]
    assert f"episode 0: stacked at step {result['outcome_step']}" in sim_log, sim_log
    assert f"episode 0 done after {result['steps']} steps" in sim_log, sim_log


def test_keyboard_teleop_drives_the_recorder_and_kill_9_keeps_finished_episodes(tmp_path, capsys):
    from vital.cli import main

    sim = node("sim_node", "task:=usb_plug")
    recorder = node("recorder_node", f"out:={tmp_path}", "operator:=keyboard", topics_param(STATE_AND_GOALS))
    teleop = node("teleop_node", "operator:=keyboard", stdin=subprocess.PIPE)
    first, cut = (tmp_path / "usb_plug" / f"episode_{i:04d}" for i in (0, 1))

    press_until(teleop, "1", lambda: list(first.glob("*.mcap")), 60, "the keyboard's start to open an episode")
    press(teleop, " ")  # clutch
    time.sleep(0.5)
    press(teleop, "wwwg")  # 3 x 5 mm along +x, close the gripper
    time.sleep(1.5)
    press_until(teleop, "2", lambda: bags.is_finished(first), 20, "the keyboard's success to finish the episode")
    press_until(teleop, "1", lambda: list(cut.glob("*.mcap")), 20, "the keyboard's start to open episode 1")
    wait_for(lambda: bags.salvageable(cut) > 0, 30, "a complete chunk of episode 1")
    recorder.send_signal(signal.SIGKILL)
    recorder.wait(10)
    stop(sim, teleop)

    assert bags.scan(tmp_path) == {"finished": [first], "unfinished": [cut]}
    assert_teleoperated_episode(first, "keyboard")
    meta = bags.read_metadata(first)

    assert main(["bags", str(tmp_path)]) == 0
    assert f"unfinished: {cut} (cut short; --recover salvages the" in capsys.readouterr().out
    assert main(["bags", str(tmp_path), "--recover"]) == 0
    assert f"recovered: {cut}" in capsys.readouterr().out
    facts = bags.read_metadata(cut)["custom_data"]
    assert facts["recovered"] == "true" and facts["success"] == "unknown" and facts["operator"] == "keyboard"
    assert bags.read_metadata(first) == meta  # untouched


def test_vr_teleop_over_websocket_moves_the_arm_and_labels_the_episode(tmp_path, monkeypatch):
    from websockets.sync.client import connect

    from vital_nodes.teleop import free_port, vr_test_client

    port = free_port()
    # HTTPS by default: the node makes its certificate on first start, kept under VITAL_CONFIG (where
    # this test's clients find it to trust)
    monkeypatch.setenv("VITAL_CONFIG", str(tmp_path / "config"))
    sim = node("sim_node", "task:=cube_stack")
    teleop = node("teleop_node", "operator:=vr", f"vr_port:={port}")
    probe, out = monitor(tmp_path, [t.EE_POSE, t.GOAL_POSE, t.TELEOP_EVENTS], duration=120)
    url = f"wss://localhost:{port}"
    trusted = lambda: ssl.create_default_context(cafile=str(tmp_path / "config" / "vr" / "cert.pem"))  # noqa: E731

    def teleop_ready() -> bool:  # the server answers, and its goal is anchored at the arm
        try:
            with connect(url, open_timeout=1, ssl=trusted()) as ws:
                ws.send(json.dumps({"position": [0, 0, 0]}))
                return any(json.loads(ws.recv())["goal"])
        except OSError:  # not up yet, or its certificate not yet written
            return False

    wait_for(teleop_ready, 60, "the VR teleop to serve its WebSocket with the arm's pose")
    wait_matched(out)  # else the "start" event can go out before the monitor hears the teleop node
    with urllib.request.urlopen(f"https://localhost:{port}/", context=trusted()) as page:  # the WebXR page
        assert page.headers["Content-Type"].startswith("text/html") and b"immersive-vr" in page.read()
    with connect(url, ssl=trusted()) as ws:  # bad input gets a one-line error naming the problem
        ws.send(json.dumps({"position": [0, 0]}))
        assert "'position' must be 3 finite numbers" in json.loads(ws.recv())["error"]
    replies = vr_test_client(url, frames=30, period=0.1)
    time.sleep(1.0)
    stop(probe, teleop, sim)

    engaged = [r["goal"][0] for r in replies if r["engaged"]]
    assert 0.02 < max(engaged) - min(engaged) <= 0.03
    seen = json.loads(out.read_text())
    assert [m["text"] for m in seen[t.TELEOP_EVENTS]] == ["start", "success"]
    goal_x = [m["position"][0] for m in seen[t.GOAL_POSE]]
    ee_x = [m["position"][0] for m in seen[t.EE_POSE]]
    assert 0.02 < max(goal_x) - min(goal_x) <= 0.03 and ee_x[-1] - ee_x[0] > 0.015


def test_full_disk_ends_the_recorders_episode_and_keeps_finished_ones(tiny_disk):
    sim = node("sim_node", "task:=usb_plug")
    gelsight = node("gelsight_node", "publish_preview:=false")
    recorder = node("recorder_node", f"out:={tiny_disk}", topics_param([t.JOINT_STATES, t.TACTILE_STRAIN]))
    teleop = node("teleop_node", "operator:=keyboard", stdin=subprocess.PIPE)
    first, second = (tiny_disk / "usb_plug" / f"episode_{i:04d}" for i in (0, 1))

    def maps_flowing() -> bool:  # under load gelsight_node can come up after the first episode started
        probe, out = monitor(tiny_disk.parent, [t.TACTILE_STRAIN], duration=2)
        assert probe.wait(60) == 0
        return bool(json.loads(out.read_text())[t.TACTILE_STRAIN])

    def recorder_has_matched_gelsight() -> bool:  # its side of discovery can lag a monitor's by seconds
        probe, out = monitor(tiny_disk.parent, [t.RECORDER_STATUS], duration=1)
        assert probe.wait(60) == 0
        statuses = [json.loads(m["text"]) for m in json.loads(out.read_text())[t.RECORDER_STATUS]]
        return any("/gelsight_node" in status["sources"].get(t.TACTILE_STRAIN, []) for status in statuses)

    wait_for(maps_flowing, 120, "the GelSight maps to flow")
    wait_for(recorder_has_matched_gelsight, 120, "the recorder's status to name gelsight_node a source of the maps")
    press_until(teleop, "1", lambda: list(first.glob("*.mcap")), 60, "the first episode to start")
    time.sleep(1.0)  # ~1 MB of tactile maps
    press_until(teleop, "2", lambda: bags.is_finished(first), 20, "the first episode to finish")
    press_until(teleop, "1", lambda: second.is_dir(), 20, "the second episode to start")  # it fills the disk
    wait_for(lambda: shutil.disk_usage(tiny_disk).free < 64 * 1024, 60, "the disk to fill")
    time.sleep(1.0)  # the recorder's next chunk meets the full disk
    assert recorder.poll() is None  # still running
    recorder_log = stop(sim, gelsight, recorder, teleop)[2]
    assert f"episode {second} ended by a write error" in recorder_log and "No space left" in recorder_log
    assert bags.scan(tiny_disk) == {"finished": [first], "unfinished": [second]}
    counts = {x["topic_metadata"]["name"]: x["message_count"]
              for x in bags.read_metadata(first)["topics_with_message_count"]}
    # a second of maps at 10 Hz, fewer on a loaded machine; every one of them readable
    assert counts[t.TACTILE_STRAIN] >= 3 and len(list(bags.read_messages(first))) == sum(counts.values())


def test_a_flooded_recorder_loses_nothing_or_counts_exactly_what_it_lost(small_bags, tmp_path):
    """Every stream of a recorded episode (six cameras, camera_info, the full-size strain map and
    preview, state, TF, goals, object poses) replayed at 5x its rate into the recorder: per topic,
    the messages recorded plus those it reports lost are exactly those sent, in order."""
    from std_srvs.srv import Trigger

    source = sorted((small_bags / "usb_plug").glob("episode_*"))[0]
    sent: dict[str, list[bytes]] = {}
    for topic, _, data in bags.read_raw_messages(source):
        sent.setdefault(topic, []).append(data)
    recorder = node("recorder_node", f"out:={tmp_path}", topics_param(sorted(sent)))
    probe, status = monitor(tmp_path, [t.RECORDER_STATUS], duration=5)
    assert probe.wait(60) == 0
    call(t.RECORDER_START, Trigger, Trigger.Request())
    # start_delay: the recorder's side of discovery can take seconds on a loaded machine, and what its
    # readers have not matched yet they never get (nor can count: its first sequence number is the baseline)
    replay = node("replay_node", f"bag:={source}", "rate:=5.0", "wait_for_subscribers:=1", "wait:=60.0",
                  "start_delay:=5.0")
    assert replay.wait(180) == 0, replay.stdout.read()
    call(t.RECORDER_STOP, Trigger, Trigger.Request())
    episode = tmp_path / "usb_plug" / "episode_0000"
    wait_for(lambda: bags.is_finished(episode), 120, "the recorder's writer thread to finish the bag")
    log = stop(recorder)[0]

    facts = bags.read_metadata(episode)["custom_data"]
    lost = json.loads(facts["lost"])
    recorded: dict[str, list[bytes]] = {}
    for topic, _, data in bags.read_raw_messages(episode):
        recorded.setdefault(topic, []).append(data)
    # what a topic's publisher sent before the recorder's first message from it (a reader matches a new
    # publisher some time after the publisher matched it; nothing sent in between reaches it)
    before = json.loads(facts["before_first"])
    for topic, messages in sent.items():
        got = recorded.get(topic, [])
        assert len(got) + lost.get(topic, 0) + before.get(topic, 0) == len(messages), \
            (topic, len(got), lost.get(topic, 0), before.get(topic, 0), len(messages))
        # what arrived came in the order sent, unchanged (DDS may pad the CDR to 4 bytes and flag it
        # in the encapsulation header: compare the payloads)
        payload = lambda data: data[4:].rstrip(b"\0")  # noqa: E731
        remaining = iter(map(payload, messages))
        assert all(any(payload(data) == m for m in remaining) for data in got), topic
    assert int(facts["lost_total"]) == sum(lost.values())
    assert f"lost {facts['lost_total']}" in log
    print(f"flood: {sum(map(len, sent.values()))} messages sent on {len(sent)} topics, "
          f"{sum(map(len, recorded.values()))} recorded, {facts['lost_total']} lost ({facts['overflowed_total']} "
          f"for want of queue room): {facts['lost']}; before the first: {facts['before_first']}")
