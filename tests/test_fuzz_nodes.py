"""Random, malformed and extreme messages (hypothesis) on every topic the lab's nodes subscribe to,
over real DDS (`vital bench fuzz-nodes`' code; its figures go in docs/reliability.md): no node exits,
each bad message is counted and each kind of them warned about once, nothing we did not expect
(a traceback) is raised, and afterwards every node's output flows again."""

import importlib.util
import json

import pytest

from vital.io import topics as t

pytest.importorskip("hypothesis", reason="the fuzzer is the test extra's hypothesis")


def test_every_node_lives_through_fuzz_on_every_topic_it_reads(request, tmp_path):
    from vital_nodes.bench_fuzz_nodes import bench_fuzz_nodes

    # policy_node too where the learning extra (torch) is installed
    policy = str(request.getfixturevalue("tiny_act")) if importlib.util.find_spec("torch") else None
    report = bench_fuzz_nodes(messages=40, seed=1, policy=policy, out=str(tmp_path))
    print("fuzz-nodes:", json.dumps({k: v for k, v in report.items() if k != "topics"}))
    readers = {topic: set(entry["readers"]) for topic, entry in report["topics"].items()}
    expected = {t.GOAL_POSE: "sim_node", t.GOAL_WIDTH: "sim_node", t.PHYSICS_STATE: "camera_node",
                t.GROUND_TRUTH: "teleop_node", t.TELEOP_EVENTS: "recorder_node"}
    if policy:
        expected.update({t.EE_POSE: "policy_node", t.GRIPPER_STATES: "policy_node", t.TACTILE_STRAIN: "policy_node",
                         t.camera_compressed("wrist"): "policy_node", t.camera_compressed("front"): "policy_node"})
    for topic, name in expected.items():  # found in the graph, and fuzzed
        assert name in readers.get(topic, set()), (topic, readers.get(topic))
        assert report["topics"][topic]["sent"] == 40
    assert all(report["running_after"].values()), report["running_after"]
    assert all(s is not None for s in report["output_again_within_s"].values()), report["output_again_within_s"]
    assert set(report["exit_codes"].values()) == {0}, report["exit_codes"]
    assert report["findings"] == []
    for name, node in report["nodes"].items():
        assert node["tracebacks"] == 0, name
        assert node["warned_first_of_kind"] == node["kinds"], (name, node)  # each kind said once, the rest counted
    for name in {name for topic, name in expected.items()}:
        assert report["nodes"][name]["ignored"] > 0, name  # bad messages reached it and were counted


def _samples():
    import numpy as np

    from vital.io import lab_messages as lm
    from vital.io import messages as msg

    ns = 1_000_000_000
    truth = {"task": "usb_plug", "seed": 3, "pad": "train", "step": 40, "stamp_ns": ns, "success": False,
             "unrecoverable": False, "done": False, "reason": "",
             "state": {"ee_pos": [0.5, 0.0, 0.3], "gripper_width": 0.08, "goal": [0.5, 0.0, 0.3, 0.08], "step": 40,
                       "objects": {"plug": [0.5, 0.1, 0.05, 1, 0, 0, 0], "plug_tip": [0.5, 0.1, 0.07],
                                   "target_port": [0.6, 0.0, 0.1], "holder": [0.5, 0.1, 0.02]}}}
    rng = np.random.default_rng(0)
    return {
        t.GOAL_POSE: (msg.pose_stamped(ns, t.WORLD_FRAME, [0.5, 0.0, 0.3]),
                      lambda m: lm.goal_position(msg.deserialize(m, t.TYPES[t.GOAL_POSE]))),
        t.GOAL_WIDTH: (lm.goal_messages(ns, [0.5, 0.0, 0.3, 0.04])[1][1],
                       lambda m: lm.width_from_goal(msg.deserialize(m, t.TYPES[t.GOAL_WIDTH]))),
        t.GROUND_TRUTH: (msg.json_string(truth), lm.ground_truth_from_message),
        t.PHYSICS_STATE: (lm.physics_state_message(ns, rng.normal(size=40), {"task": "usb_plug", "seed": 3, "pad": "train",
                                                                          "step": 40})[1], lm.parse_physics_state),
        t.EE_POSE: (msg.pose_stamped(ns, t.WORLD_FRAME, [0.5, 0.0, 0.3]),
                    lambda m: lm.ee_position(msg.deserialize(m, t.TYPES[t.EE_POSE]))),
        t.GRIPPER_STATES: (msg.joint_state(ns, t.FINGER_NAMES, [0.02, 0.02]),
                           lambda m: lm.gripper_width(msg.deserialize(m, t.TYPES[t.GRIPPER_STATES]))),
        t.camera_compressed("wrist"): (
            msg.compressed_image(ns, "wrist", rng.integers(0, 255, (12, 16, 3), dtype=np.uint8)),
            lambda m: lm.observation_from_messages(_arm(msg) | {t.camera_compressed("wrist"): msg.deserialize(
                m, t.TYPES[t.camera_compressed("wrist")])}, cameras=("wrist",))),
        t.TACTILE_STRAIN: (msg.image(ns, t.GELSIGHT_FRAME, rng.normal(size=(8, 10, 3)).astype(np.float32), "32FC3"),
                           lambda m: lm.observation_from_messages(_arm(msg) | {t.TACTILE_STRAIN: msg.deserialize(
                               m, t.TYPES[t.TACTILE_STRAIN])}, tactile=True)),
    }


def _arm(msg) -> dict:
    return {t.EE_POSE: msg.deserialize(msg.pose_stamped(1, t.WORLD_FRAME, [0.5, 0.0, 0.3]), t.TYPES[t.EE_POSE]),
            t.GRIPPER_STATES: msg.deserialize(msg.joint_state(1, t.FINGER_NAMES, [0.02, 0.02]), t.TYPES[t.GRIPPER_STATES])}


@pytest.mark.parametrize("topic", list(_samples()))
def test_what_a_node_reads_off_a_topic_is_a_value_or_a_bad_message_never_another_error(topic):
    """The readers nodes apply to each subscribed topic, on the fuzzer's messages in-process: they
    return, or raise BadMessage (counted and warned about by kind); any other exception is a fault."""
    from hypothesis import HealthCheck, given, settings

    from vital.io.messages import BadMessage
    from vital_nodes.bench_fuzz_nodes import message_strategy

    sample, read = _samples()[topic]
    read(sample)  # the sample itself reads

    @settings(max_examples=300, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(message_strategy(topic, sample))
    def reads_or_says_why(drawn):
        generator, data = drawn
        try:
            read(data)
        except BadMessage:
            pass

    reads_or_says_why()
