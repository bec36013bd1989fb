"""Reliable sensor streams between real processes survive a reader that is not scheduled for a while
(a loaded machine): vital_nodes/fastdds_profile.xml, which every vital_nodes process loads.

The reader here is stopped (SIGSTOP) for 1.5 s every 4 s: less than a sensor topic's 2 s of history,
so a sample is lost only if the writer learns too late that the reader missed it. With Fast DDS's
3 s default heartbeat, camera_info lost 2 of 388 messages in this setting (docs/reliability.md)."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import vital_nodes  # noqa: F401  (names the profile in this process's environment, as in every node's)

STALL_S, EVERY_S = 1.5, 4.0

_SCRIPT = """
import json, sys, time
import numpy as np
from vital.io import lab_messages as lm
from vital.io import topics as t
from vital_nodes.ros import STOP, SpunNode, raw_publisher, raw_subscription

CAMERA = "wrist"
TOPICS = (t.camera_info(CAMERA), t.camera_image(CAMERA), t.TACTILE_STRAIN)
role = sys.argv[1]
spun = SpunNode(f"dds_{role}")
if role == "publisher":
    out = {topic: raw_publisher(spun.node, topic) for topic in TOPICS}
    rgb = np.random.default_rng(0).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    strain = np.random.default_rng(1).random((240, 320, 3), dtype=np.float32)
    sent = 0
    end = time.monotonic() + float(sys.argv[2])
    while time.monotonic() < end:
        ns = time.time_ns()
        for topic, data in lm.camera_messages(ns, CAMERA, rgb, np.eye(3)) + lm.tactile_messages(ns, strain):
            if topic in out:
                out[topic].publish(data)
        sent += 1
        time.sleep(0.1)
    time.sleep(2.0)  # the last ones acknowledged before the writers go
    print(json.dumps({"sent": sent}), flush=True)
else:
    import signal
    seen = {topic: [] for topic in TOPICS}
    for topic in TOPICS:
        raw_subscription(spun.node, topic, lambda data, info, topic=topic: seen[topic].append(
            info["publication_sequence_number"]), depth=100)
    signal.signal(signal.SIGTERM, lambda *_: STOP.set())
    print("subscribed", flush=True)
    while not STOP.is_set():
        time.sleep(0.05)
    print(json.dumps({topic: sorted(numbers) for topic, numbers in seen.items()}), flush=True)
spun.close()
"""


def test_a_reader_stopped_for_a_while_gets_every_message_of_a_10_hz_reliable_stream(tmp_path):
    script = tmp_path / "dds_stream.py"
    script.write_text(_SCRIPT)
    assert Path(os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"]).name == "fastdds_profile.xml"
    reader = subprocess.Popen([sys.executable, str(script), "subscriber"], stdout=subprocess.PIPE, text=True)
    writer = None
    try:
        assert reader.stdout.readline().strip() == "subscribed"
        writer = subprocess.Popen([sys.executable, str(script), "publisher", "40"], stdout=subprocess.PIPE, text=True)
        time.sleep(4.0)  # matched, streaming
        while writer.poll() is None:
            reader.send_signal(signal.SIGSTOP)
            time.sleep(STALL_S)
            reader.send_signal(signal.SIGCONT)
            time.sleep(EVERY_S)
        sent = json.loads(writer.communicate(timeout=30)[0])["sent"]
        reader.send_signal(signal.SIGTERM)
        seen = json.loads(reader.communicate(timeout=30)[0].splitlines()[-1])
    finally:
        for proc in (reader, writer):
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGCONT)
                proc.kill()
    for topic, numbers in seen.items():
        assert len(numbers) >= sent - 40, (topic, len(numbers), sent)  # the first ones may precede the match
        missing = sorted(set(range(numbers[0], numbers[-1] + 1)) - set(numbers))
        assert missing == [], f"{topic}: {len(missing)} of {len(numbers) + len(missing)} lost: {missing[:10]}"
