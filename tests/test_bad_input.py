"""A node survives one bad message, over real DDS: malformed ground truth in the recorder and the
scripted teleop, an episode the recorder cannot create, an undecodable JPEG in policy_node. Each
draws a warning that names it, and the node keeps running."""

import json
import signal
import threading
import time

import numpy as np
import pytest
from std_srvs.srv import Trigger

from ros_procs import call, monitor, node, stop, wait_for
from vital.io import bags
from vital.io import messages as msg
from vital.io import topics as t


def bag_of(path, messages, facts=None):
    """An episode bag of (topic, CDR bytes) pairs, 100 ms apart."""
    writer = bags.EpisodeWriter(path, facts or {"task": "cube_stack", "seed": 0})
    for i, (topic, data) in enumerate(messages):
        writer.write(topic, 1_000_000_000 + i * 100_000_000, data)
    return writer.close()


def test_recorder_and_teleop_survive_bad_ground_truth_and_an_episode_that_cannot_be_created(tmp_path):
    blocked = tmp_path / "not_a_folder"
    blocked.write_text("a file where the bag root should be")
    recorder = node("recorder_node", f"out:={blocked}")
    teleop = node("teleop_node")
    bad = [msg.string("{not json"), msg.json_string({"task": "cube_stack", "state": {}}), b"\x00\x01\x02",
           msg.json_string([1, 2])]
    bag = bag_of(tmp_path / "bad_truth" / "episode_0000", [(t.GROUND_TRUTH, data) for data in bad])
    replay = node("replay_node", f"bag:={bag}", "wait_for_subscribers:=2", "wait:=60.0")
    assert replay.wait(90) == 0, replay.stdout.read()
    response = call(t.RECORDER_START, Trigger, Trigger.Request(), check=False)
    # under its task parameter's folder: no ground truth was good enough to name the episode
    assert not response.success and f"cannot create episode {blocked}/usb_plug/episode_0000" in response.message
    assert recorder.poll() is None and teleop.poll() is None  # both still up
    recorder_log, teleop_log = stop(recorder, teleop)
    for log in (recorder_log, teleop_log):
        assert f"{t.GROUND_TRUTH}: ignored a message: not JSON" in log, log
    assert "cannot create episode" in recorder_log


def test_policy_node_holds_one_tick_for_an_undecodable_frame_and_goes_on(request, small_bags, tmp_path):
    pytest.importorskip("torch", reason="policy_node needs the learning extra")
    tiny_act = request.getfixturevalue("tiny_act")
    episode = sorted((small_bags / "usb_plug").glob("episode_*"))[0]
    streams = [t.EE_POSE, t.GRIPPER_STATES, t.camera_compressed("wrist"), t.camera_compressed("front"),
               t.TACTILE_STRAIN]
    messages, wrist_frames = [], 0
    for topic, _, data in bags.read_raw_messages(episode, streams):
        if topic == t.camera_compressed("wrist"):
            wrist_frames += 1
            # a second of frames whose JPEG bytes are garbage, in well-formed messages: under load the
            # node's 10 Hz tick can miss a single frame (the next one replaces it unread)
            if 15 <= wrist_frames < 25:
                frame = msg.deserialize(data, t.TYPES[topic])
                data = msg.serialize(type(frame)(header=frame.header, format=frame.format,
                                                 data=np.frombuffer(b"not a jpeg" * 10, np.uint8)))
        messages.append((topic, data))
        if wrist_frames > 40:
            break
    writer = bags.EpisodeWriter(tmp_path / "bag" / "episode_0000", {"task": "usb_plug", "seed": 20})
    for topic, data in messages:  # each at its header's stamp: a step's five streams together, 100 ms apart
        writer.write(topic, msg.stamp_ns(msg.deserialize(data, t.TYPES[topic]).header), data)
    bag = writer.close()
    probe, out = monitor(tmp_path, [t.GOAL_POSE], duration=120)
    # a generous stale_after: a loaded machine's late frames must not hold the tick instead
    policy = node("policy_node", f"policy:={tiny_act}", "autostart:=true", "stale_after:=5.0")
    said: list[str] = []
    threading.Thread(target=lambda: said.extend(iter(policy.stdout.readline, "")), daemon=True).start()
    # the bag over and over: on a loaded machine the policy's readers can match the replay's
    # publishers seconds late, and what was sent before they matched never reaches them
    replay = node("replay_node", f"bag:={bag}", "loop:=true")
    # counted, the first one warned about; the tick holds the arm
    bad_frame = f"{t.camera_compressed('wrist')}: ignored a message: compressed image does not decode"
    wait_for(lambda: any(bad_frame in line for line in said), 120, "policy_node to meet the undecodable frames")
    time.sleep(4.0)  # the rest of the bag: good frames again
    assert policy.poll() is None  # still running
    stop(replay, probe)
    policy.send_signal(signal.SIGINT)  # its output goes to the reader thread, so not through stop()
    assert policy.wait(30) == 0, "".join(said)
    goals = json.loads(out.read_text())[t.GOAL_POSE]
    assert len(goals) > 20 and all(np.all(np.isfinite(g["position"])) for g in goals)


def test_mutated_bags_are_skipped_or_recovered_and_named_never_crash_or_hang(small_bags):
    from vital.bench.fuzz import MUTATIONS, fuzz_bags

    sources = bags.scan(small_bags / "usb_plug")["finished"]
    report = fuzz_bags(sources, copies=2 * len(MUTATIONS), seed=1, timeout_s=120, progress=False)
    assert report["findings"] == []  # no reader raised anything unnamed, hung or crashed
    for reader, by_mutation in report["outcomes"].items():
        assert sum(sum(c.values()) for c in by_mutation.values()) == 2 * len(MUTATIONS), reader
    # a flipped bit in a compressed, checksummed chunk never loads as if nothing happened
    assert report["outcomes"]["loader"]["bitflip"] == {"skipped": 2}
    assert report["outcomes"]["recover"]["bitflip"] == {"damaged (named)": 2}


def test_replay_node_refuses_a_damaged_bag_in_one_line(small_bags, tmp_path):
    import random
    import shutil

    from vital.bench.fuzz import MUTATIONS

    bag = tmp_path / "usb_plug" / "episode_0000"
    shutil.copytree(sorted((small_bags / "usb_plug").glob("episode_*"))[0], bag)
    MUTATIONS["chunk_drop"](bag, random.Random(0))
    replay = node("replay_node", f"bag:={bag}")
    log = replay.communicate(timeout=60)[0]
    assert replay.returncode == 2, log
    assert f"episode bag {bag} is damaged" in log and "Traceback" not in log


def _variants(path, tmp_path):
    """Damaged and foreign copies of a checkpoint, each named by what was done to it."""
    import torch

    data = path.read_bytes()
    blob = torch.load(path, map_location="cpu", weights_only=True)
    out = {}

    def write(name, content):
        out[name] = tmp_path / f"{name}.pt"
        out[name].write_bytes(content) if isinstance(content, bytes) else torch.save(content, out[name])

    rng = np.random.default_rng(0)
    for fraction in (0.0, 0.001, 0.3, 0.9, 0.999):
        write(f"cut_at_{fraction}", data[:int(len(data) * fraction)])
    write("random_bytes", rng.integers(0, 256, 4096, dtype=np.uint8).tobytes())
    write("json_text", b'{"kind": "vital_policy"}')
    write("a_list", [1, 2, 3])
    write("no_kind", {k: v for k, v in blob.items() if k != "kind"})
    write("encoders_kind", {**blob, "kind": "vital_encoders"})
    for key in ("config", "weights", "stats", "policy"):
        write(f"without_{key}", {k: v for k, v in blob.items() if k != key})
    config = json.loads(blob["config"])
    write("unknown_config_key", {**blob, "config": json.dumps({**config, "flux_capacitor": 1.21})})
    write("config_value_of_wrong_type", {**blob, "config": json.dumps({**config, "hidden_dim": "wide"})})
    write("config_not_json", {**blob, "config": "{hidden_dim: 64"})
    write("unknown_policy_kind", {**blob, "policy": "telepathy"})
    write("stats_not_json", {**blob, "stats": "[["})
    weights = dict(blob["weights"])
    first = next(k for k, v in weights.items() if v.ndim == 2)
    write("weights_of_other_shapes", {**blob, "weights": {**weights, first: torch.zeros(3, 3)}})
    write("weights_missing_one", {**blob, "weights": {k: v for k, v in weights.items() if k != first}})
    write("weights_with_an_extra", {**blob, "weights": {**weights, "extra.weight": torch.zeros(2)}})
    return out


def test_damaged_or_foreign_checkpoints_are_one_line_errors_naming_the_file(request, tmp_path):
    """Every way a checkpoint can be cut short, foreign, or made by another version ends in one
    ValueError line naming the file (the CLI prints it and exits 2): none escapes as torch's or a
    dataclass's traceback, and none loads."""
    pytest.importorskip("torch", reason="checkpoints need the learning extra")
    from vital.models.config import load_resume_state
    from vital.training.train import checkpoint_config, load_policy

    tiny_act = request.getfixturevalue("tiny_act")
    variants = _variants(tiny_act, tmp_path)
    for name, path in variants.items():
        # checkpoint_config reads the config alone: the weights' faults are load_policy's to find
        weights_or_stats = name.startswith("weights") or name in ("without_weights", "without_stats", "stats_not_json")
        for load in (load_policy,) if weights_or_stats else (load_policy, checkpoint_config):
            with pytest.raises(ValueError) as caught:
                load(path)
            text = str(caught.value)
            assert str(path) in text and "\n" not in text, (name, load.__name__, text)
    # a resume state (no kind of its own) cut short or foreign: one line that says what to do
    _, config = checkpoint_config(tiny_act)
    for name in ("cut_at_0.3", "random_bytes", "a_list"):
        with pytest.raises(ValueError, match=f"{name}.pt .*delete it"):
            load_resume_state(variants[name], config)
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-m", "vital", "eval", "--policy", str(variants["weights_of_other_shapes"]),
                           "--task", "usb_plug", "--trials", "1"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 2 and done.stderr.strip().count("\n") == 0, done.stderr
    assert "weights_of_other_shapes.pt does not fit this version of vital" in done.stderr
