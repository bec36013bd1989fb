"""The ROS graph acts as the in-process evaluation does: driven over real DDS by sim_node, camera_node
and gelsight_node, policy_node publishes the goals that the same checkpoint's ``select_action`` gives
in-process for the same observations, decoded from the recorded messages by the one function that
policy_node uses (vital.io.lab_messages.observation_from_messages). Diffusion Policy plans ahead on
policy_node's worker thread and in the foreground in-process; both draw their sampling noise from
torch's generator seeded with the node's ``seed``."""

import numpy as np
import pytest
import torch

from ros_procs import node, stop, trigger, wait_for
from sim_bridge import LabConfig
from sim_bridge.lab import GRIPPER_MAX
from vital.io import bags
from vital.io import lab_messages as lm
from vital.io import messages as msg
from vital.io import topics as t
from vital.training.train import load_policy

CAMERAS = ("wrist", "front")  # the tiny checkpoints'
STEPS = 20  # policy steps to compare


@pytest.mark.parametrize("checkpoint", ["tiny_act", "tiny_diffusion"])
def test_policy_node_publishes_the_in_process_policys_goals_for_the_same_observations(checkpoint, request, tmp_path):
    checkpoint = request.getfixturevalue(checkpoint)
    observed = [t.EE_POSE, t.GRIPPER_STATES, *(t.camera_compressed(c) for c in CAMERAS), t.TACTILE_STRAIN]
    recorded_topics = ",".join(f"'{topic}'" for topic in [*observed, t.GOAL_POSE])
    sim = node("sim_node", "task:=usb_plug", "seed:=3")
    gelsight = node("gelsight_node", "publish_preview:=false")
    cameras = node("camera_node", f"cameras:={list(CAMERAS)}", "height:=48", "width:=64", "publish_raw:=false")
    recorder = node("recorder_node", f"out:={tmp_path / 'bags'}", f"topics:=[{recorded_topics}]")
    trigger(t.RECORDER_START)
    steps_dir = tmp_path / "steps"
    policy_node = node("policy_node", f"policy:={checkpoint}", "noise_std:=0.0", "seed:=5", "plan_ahead:=2",
                       "autostart:=true", f"observation_log:={steps_dir}")
    wait_for(lambda: len(list(steps_dir.glob("step_*.npz"))) >= STEPS, 120, f"{STEPS} policy steps")
    stop(policy_node)
    stop(recorder, cameras, gelsight, sim)

    # every message the recorder got, by topic and header stamp
    episode = tmp_path / "bags" / "usb_plug" / "episode_0000"
    recorded = {(topic, msg.stamp_ns(m.header)): m for topic, _, m in bags.read_messages(episode)}
    workspace = LabConfig()
    low, high = np.array([*workspace.workspace_low, 0.0]), np.array([*workspace.workspace_high, GRIPPER_MAX])
    policy = load_policy(checkpoint)
    if policy.chunks is not None:
        policy.plan_ahead(2, background=False)
    torch.manual_seed(5)
    steps = [np.load(path) for path in sorted(steps_dir.glob("step_*.npz"))]
    unrecorded = []  # goals published before the recorder's subscription matched (volatile, as on a robot)
    for i, step in enumerate(steps):
        used = {topic: recorded[topic, int(ns)] for topic, ns in zip(step["streams"], step["stamps_ns"])}
        obs = lm.observation_from_messages(used, CAMERAS, tactile=True)
        # the recorded messages decode to exactly what policy_node gave its policy
        for camera in CAMERAS:
            np.testing.assert_array_equal(obs["images"][camera], step[f"image_{camera}"])
        np.testing.assert_array_equal(obs["tactile"], step["tactile"])
        np.testing.assert_array_equal([*obs["ee_pos"], obs["gripper_width"]], [*step["ee_pos"], step["gripper_width"]])
        # ... and the in-process policy, stepped through the same sequence (reset where policy_node
        # reset it, after holding for a stream that lagged), acts as it did
        if step["steps_since_reset"] == 0:
            policy.reset()
        action = policy.select_action(obs)
        np.testing.assert_allclose(action, step["action"], atol=1e-5)
        published = recorded.get((t.GOAL_POSE, int(step["goal_stamp_ns"])))
        if published is None:
            unrecorded.append(i)
            continue
        np.testing.assert_allclose(msg.pose_position(published), np.clip(action, low, high)[:3], atol=1e-5)
    # DDS discovery under load can miss the first goals, and the last one may not be delivered before
    # policy_node exits (stopped right after publishing it); never others
    missed = [i for i in unrecorded if i != len(steps) - 1]
    assert missed == list(range(len(missed))) and len(steps) - len(unrecorded) >= STEPS // 2, unrecorded
    ee_stamps = {int(step["stamps_ns"][list(step["streams"]).index(t.EE_POSE)]) for step in steps}
    assert len(steps) >= STEPS and len(ee_stamps) > STEPS // 2  # the policy acted on a live, changing graph
