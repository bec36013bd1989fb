"""policy_node over real DDS: a trained checkpoint drives the simulated Panda through sim_node,
camera_node and gelsight_node; cutting a camera stream makes it hold, and it resumes."""

import json
import signal
import threading
import time

import numpy as np

from ros_procs import monitor, node, set_bool, stop, wait_for
from vital.io import topics as t

CAMERAS = ("camera_node", "cameras:=['wrist','front']", "height:=48", "width:=64")


def test_policy_drives_the_arm_holds_without_a_camera_and_resumes(tiny_act, tmp_path):
    sim = node("sim_node", "task:=usb_plug", "seed:=3")
    gelsight = node("gelsight_node")
    cameras = node(*CAMERAS)
    probe, out = monitor(tmp_path, [t.EE_POSE, t.GOAL_POSE], duration=120)
    policy = node("policy_node", f"policy:={tiny_act}", "noise_std:=0.0025", "overrides:=['ensemble_k=0.01']")
    log: list[str] = []
    threading.Thread(target=lambda: log.extend(iter(policy.stdout.readline, "")), daemon=True).start()
    said = lambda text: lambda: any(text in line for line in log)  # noqa: E731

    # it starts disabled: nothing is commanded, however live the sensors, until ~/enable
    wait_for(said("disabled: commanding nothing until /policy_node/enable"), 60, "policy_node to start disabled")
    time.sleep(3.0)
    enabled_ns = time.time_ns()
    assert set_bool("/policy_node/enable", True) == "enabled: the policy commands the arm"
    wait_for(said("resuming the policy"), 60, "policy_node to drive once every stream arrives")
    assert said("act (visuotactile, ensembling=newest ensemble_k=0.01)")()  # a deployment setting from its parameter
    time.sleep(3.0)
    cameras.send_signal(signal.SIGINT)
    cameras.wait(15)
    wait_for(said("holding: no recent data on /camera/"), 30, "policy_node to hold without cameras")
    held_at = len(log)
    cameras = node(*CAMERAS)
    wait_for(lambda: any("resuming the policy" in line for line in log[held_at:]), 60,
             "policy_node to resume when the cameras are back")
    time.sleep(2.0)
    assert set_bool("/policy_node/enable", False) == "disabled: holding the arm's pose, commanding nothing"
    disabled_ns = time.time_ns()
    time.sleep(2.0)
    probe.send_signal(signal.SIGINT)
    probe.wait(15)
    policy.send_signal(signal.SIGINT)
    assert policy.wait(15) == 0
    stop(cameras, gelsight, sim)

    seen = json.loads(out.read_text())
    received = np.array([m["received_ns"] for m in seen[t.GOAL_POSE]])
    assert received.min() > enabled_ns and received.max() < disabled_ns + 500_000_000  # nothing while disabled
    goals = np.array([m["position"] for m in seen[t.GOAL_POSE]])
    poses = np.array([m["position"] for m in seen[t.EE_POSE]])
    assert len(goals) > 40 and np.all(np.isfinite(goals))
    assert np.linalg.norm(poses - poses[0], axis=1).max() > 0.005  # the policy moved the arm
