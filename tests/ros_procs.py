"""Helpers of the ROS graph tests: nodes as real processes, a monitor process, waiting on a condition,
the checks of a teleoperated episode."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from vital.io import bags
from vital.io import lab_messages as lm
from vital.io import messages as msg
from vital.io import topics as t

_started: list[subprocess.Popen] = []


def start(args, **kwargs) -> subprocess.Popen:
    """A process with its output captured as text; killed after the test if still running."""
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **kwargs)
    _started.append(proc)
    return proc


def kill_leftovers() -> None:
    """SIGKILL what a (failed) test left running."""
    while _started:
        proc = _started.pop()
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def node(module, *params, name=None, ns=None, **kwargs):
    """``python -m vital_nodes.<module> --ros-args -p ... [-r __node:=name] [-r __ns:=ns]``."""
    args = [sys.executable, "-m", f"vital_nodes.{module}", "--ros-args"]
    for p in params:
        args += ["-p", p]
    if name:
        args += ["-r", f"__node:={name}"]
    if ns:
        args += ["-r", f"__ns:={ns}"]
    return start(args, **kwargs)


def monitor(tmp_path, topics, duration, name=None):
    """A monitor_node writing what it received on ``topics`` to the returned JSON path."""
    out = tmp_path / f"monitor_{time.monotonic_ns()}.json"
    quoted = ",".join(f"'{x}'" for x in topics)
    proc = node("monitor_node", f"topics:=[{quoted}]", f"duration:={float(duration)}", f"out:={out}", name=name)
    return proc, out


def wait_matched(out, timeout: float = 60.0) -> None:
    """Wait until the monitor writing ``out`` has discovered a publisher on each of its topics."""
    wait_for(Path(f"{out}.matched").exists, timeout, "the monitor to discover a publisher on each topic")


def call(service: str, srv_type, request, timeout: float = 60.0, check: bool = True):
    """Call ``service`` from this process (in an rclpy context of its own); its response, which
    must report success (with ``check``)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    try:
        caller = rclpy.create_node("test_caller", context=context)
        client = caller.create_client(srv_type, service)
        assert client.wait_for_service(timeout_sec=timeout), f"no {service} service within {timeout} s"
        future = client.call_async(request)
        rclpy.spin_until_future_complete(caller, future, SingleThreadedExecutor(context=context), timeout)
        response = future.result()
        assert response is not None and (not check or response.success), f"{service} failed: {response}"
        caller.destroy_node()
        return response
    finally:
        rclpy.shutdown(context=context)


def trigger(service: str, timeout: float = 60.0) -> str:
    """Call a std_srvs/Trigger service; its message."""
    from std_srvs.srv import Trigger

    return call(service, Trigger, Trigger.Request(), timeout).message


def set_bool(service: str, value: bool, timeout: float = 60.0) -> str:
    """Call a std_srvs/SetBool service; its message."""
    from std_srvs.srv import SetBool

    return call(service, SetBool, SetBool.Request(data=value), timeout).message


def wait_for(predicate, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


def _communicate(proc: subprocess.Popen, timeout: float) -> str:
    """The process's output once it exits; if it does not within ``timeout``, its threads' stacks
    (faulthandler on SIGUSR1, registered by vital_nodes.ros.run) in the assertion that fails the test."""
    try:
        return proc.communicate(timeout=timeout)[0]
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGUSR1)
        time.sleep(2.0)
        proc.kill()
        log = proc.communicate()[0]
        raise AssertionError(f"{' '.join(proc.args)} did not exit within {timeout} s of SIGINT:\n{log}") from None


def communicate_group(proc: subprocess.Popen, timeout: float) -> str:
    """The output of a process that leads its own process group (``start_new_session``) once it
    exits; if it does not within ``timeout``, the group's processes still alive (command and state)
    and every thread's stack of each (faulthandler on SIGUSR1: nodes and `vital bringup` register
    it) in the assertion that fails the test."""
    try:
        return proc.communicate(timeout=timeout)[0]
    except subprocess.TimeoutExpired:
        alive = subprocess.run(["ps", "-o", "pid,stat,etime,args", "-g", str(proc.pid)],
                               capture_output=True, text=True).stdout
        os.killpg(proc.pid, signal.SIGUSR1)
        time.sleep(2.0)
        os.killpg(proc.pid, signal.SIGKILL)
        log = proc.communicate()[0]
        raise AssertionError(f"{' '.join(proc.args)} did not exit within {timeout} s of its signal; still "
                             f"running:\n{alive}\n{log[-20000:]}") from None


def stop(*procs, timeout=15) -> list[str]:
    """SIGINT each process (a node's clean shutdown); their logs, after asserting each exited with 0."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    logs = [_communicate(p, timeout) for p in procs]
    for p, log in zip(procs, logs):
        assert p.returncode == 0, log
    return logs


def assert_topic_types(path: Path) -> None:
    """Each topic of a finished bag has its vital.io.topics type in metadata.yaml and in its MCAP
    channel's schema, read by the independent mcap reader (a failure shows both sides)."""
    from mcap.reader import make_reader

    listed = {x["topic_metadata"]["name"]: x["topic_metadata"]["type"]
              for x in bags.read_metadata(path)["topics_with_message_count"]}
    with open(next(Path(path).glob("*.mcap")), "rb") as f:
        summary = make_reader(f).get_summary()
    schemas = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    expected = {topic: t.TYPES[topic] for topic in listed}
    assert listed == expected and schemas == expected, f"metadata.yaml {listed}, MCAP channels {schemas}"


def assert_teleoperated_episode(path: Path, operator: str) -> None:
    """An episode a test's operator recorded by clutching, moving 3 x 5 mm along +x and closing the
    gripper, then pressing success: its facts, its goals and the arm that followed them."""
    facts = bags.read_metadata(path)["custom_data"]
    assert facts["success"] == "True" and facts["operator"] == operator, facts
    assert_topic_types(path)
    goals = [msg.pose_position(m)[0] for _, _, m in bags.read_messages(path, [t.GOAL_POSE])]
    widths = [lm.width_from_goal(m) for _, _, m in bags.read_messages(path, [t.GOAL_WIDTH])]
    assert np.isclose(max(goals) - min(goals), 0.015) and widths[0] == 0.08 and widths[-1] == 0.0
    ee = [msg.pose_position(m)[0] for _, _, m in bags.read_messages(path, [t.EE_POSE])]
    assert ee[-1] - ee[0] > 0.01  # the arm followed
