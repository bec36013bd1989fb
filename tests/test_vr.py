"""The VR teleop server over a real WebSocket: every message validated, one operator at a time with
an explicit takeover, a deadman that releases the clutch, pose jumps and floods refused; a refusal
is an error answer and the connection stays up."""

import json
import time

import numpy as np
import pytest
from websockets.sync.client import connect

from vital_nodes.teleop import MAX_MESSAGE_CHARS, VrSource


@pytest.fixture
def server():
    source = VrSource(port=0, tls=False)  # plain ws on loopback (TLS, tokens and Origins: the last tests)
    yield source, f"ws://127.0.0.1:{source.port}"
    source.close()


def frame(x=0.0, clutch=True, trigger=0.0, **extra) -> str:
    return json.dumps({"position": [x, 0.0, 0.0], "clutch": clutch, "trigger": trigger, **extra})


@pytest.mark.parametrize("bad, reason", [
    ('{"position": [0, 0, 0], "trigger": "x"}', "'trigger' must be a number from 0 to 1"),
    ('{"position": [0, 0, 0], "trigger": NaN}', "'trigger' must be a number from 0 to 1"),
    ('{"position": [0, 0, 0], "trigger": 1.5}', "'trigger' must be a number from 0 to 1"),
    ('{"position": [0, 0, 0], "clutch": "false"}', "'clutch' must be true or false"),
    ('{"position": [0, true, 0]}', "'position' must be 3 finite numbers"),
    ('{"position": [0, 0, Infinity]}', "'position' must be 3 finite numbers"),
    ('{"position": [0, 0]}', "'position' must be 3 finite numbers"),
    ('{"position": [0, 0, 0], "buttons": "a"}', "'buttons' must be a list"),
    ('{"position": [0, 0, 0], "buttons": ["self-destruct"]}', "unknown buttons ['self-destruct']"),
    ('{"position": [0, 0, 0], "speed": 9}', "unknown fields ['speed']"),
    ('{"position": [0, 0, 0], "sent": "now"}', "'sent' must be a finite number"),
    ('[1, 2, 3]', "must be a JSON object"),
    ("{not json", "must be JSON"),
    (json.dumps({"position": [0, 0, 0], "buttons": [], "pad": "x" * MAX_MESSAGE_CHARS}), "characters refused"),
])
def test_a_bad_message_is_answered_and_dropped_and_the_connection_stays_up(server, bad, reason):
    source, url = server
    with connect(url) as ws:
        ws.send(frame(0.0, clutch=True, trigger=0.2))
        assert "goal" in json.loads(ws.recv())
        ws.send(bad)
        assert reason in json.loads(ws.recv())["error"]
        sample = source.sample()
        assert sample.clutch and sample.trigger == 0.2  # nothing of the bad message reached the controls
        ws.send(frame(0.001, clutch=True, trigger=0.3))
        assert "goal" in json.loads(ws.recv())  # still connected, still served
        assert source.sample().trigger == 0.3


def test_the_deadman_releases_the_clutch_on_silence_and_on_disconnect(server):
    source, url = server
    with connect(url) as ws:
        ws.send(frame(clutch=True))
        ws.recv()
        assert source.sample().clutch
        time.sleep(source.deadman_s + 0.15)
        assert not source.sample().clutch  # silence: released, the arm holds
        ws.send(frame(0.001, clutch=True))
        ws.recv()
        assert source.sample().clutch
    time.sleep(0.1)
    assert not source.sample().clutch  # disconnected
    assert source.operator is None


def test_a_pose_jump_is_refused(server):
    source, url = server
    with connect(url) as ws:
        ws.send(frame(0.0, clutch=True))
        ws.recv()
        ws.send(frame(0.10, clutch=True))  # 10 cm in one message
        assert "position jumped 0.100 m" in json.loads(ws.recv())["error"]
        np.testing.assert_allclose(source.sample().position, [0.0, 0.0, 0.0])
        ws.send(frame(0.10, clutch=False))  # released: the controller may be anywhere
        assert "goal" in json.loads(ws.recv())


def test_one_operator_at_a_time_and_an_explicit_takeover(server):
    source, url = server
    with connect(url) as first, connect(url) as second:
        first.send(frame(0.0))
        first.recv()
        second.send(frame(0.5))
        assert json.loads(second.recv())["error"].startswith("busy: another operator has the controls")
        np.testing.assert_allclose(source.sample().position, [0.0, 0.0, 0.0])
        second.send(frame(0.5, takeover=True))
        assert "goal" in json.loads(second.recv())
        assert json.loads(first.recv())["error"] == "taken over by another client"
        np.testing.assert_allclose(source.sample().position, [0.5, 0.0, 0.0])
        second.send(frame(0.501))
        assert "goal" in json.loads(second.recv())


def test_a_flood_is_refused_beyond_the_rate_cap(server):
    source, url = server
    with connect(url) as ws:
        for i in range(200):
            ws.send(frame(0.0001 * i))
        replies = [json.loads(ws.recv()) for _ in range(200)]
    refused = [r for r in replies if "error" in r]
    assert refused and all("messages a second: refused" in r["error"] for r in refused)
    assert len(replies) - len(refused) <= source.max_rate_hz


def test_https_with_a_certificate_made_on_first_start_and_kept(tmp_path, monkeypatch):
    import ssl
    import urllib.request

    monkeypatch.setenv("VITAL_CONFIG", str(tmp_path))
    source = VrSource(port=0)  # TLS is the default
    cert = tmp_path / "vr" / "cert.pem"
    try:
        assert source.url == f"https://localhost:{source.port}/" and cert.exists()
        assert (tmp_path / "vr" / "key.pem").stat().st_mode & 0o077 == 0  # the key is its owner's alone
        trusted = ssl.create_default_context(cafile=str(cert))  # verifies the chain and the name localhost
        with urllib.request.urlopen(source.url, context=trusted) as page:
            assert b"immersive-vr" in page.read()
        with connect(f"wss://localhost:{source.port}", ssl=trusted) as ws:
            ws.send(frame())
            assert "goal" in json.loads(ws.recv())
    finally:
        source.close()
    made = cert.read_bytes()
    again = VrSource(port=0)
    again.close()
    assert cert.read_bytes() == made  # kept: a headset that accepted it once keeps it


def test_off_loopback_a_token_is_required_and_the_origin_must_be_the_pages(tmp_path, monkeypatch):
    import urllib.error
    import urllib.request

    from websockets.exceptions import InvalidStatus

    source = VrSource(host="0.0.0.0", port=0, tls=False)
    try:
        assert source.token and source.url.endswith(f"?token={source.token}")
        base = f"127.0.0.1:{source.port}"
        with pytest.raises(urllib.error.HTTPError, match="403"):
            urllib.request.urlopen(f"http://{base}/")
        with urllib.request.urlopen(f"http://{base}/?token={source.token}") as page:
            assert b"immersive-vr" in page.read()
        for url, origin in ((f"ws://{base}/", f"http://{base}"),                       # no token
                            (f"ws://{base}/?token=wrong", f"http://{base}"),           # a wrong one
                            (f"ws://{base}/?token={source.token}", "https://evil.example"),  # another site
                            (f"ws://{base}/?token={source.token}", None)):             # no Origin off loopback
            with pytest.raises(InvalidStatus, match="403"):
                connect(url, origin=origin)
        with connect(f"ws://{base}/?token={source.token}", origin=f"http://{base}") as ws:
            ws.send(frame())
            assert "goal" in json.loads(ws.recv())
            assert source.sample().clutch  # only the accepted client reached the controls (while connected)
    finally:
        source.close()


def test_an_answer_echoes_the_send_time_and_carries_the_recording_state(server):
    source, url = server
    with connect(url) as ws:
        ws.send(frame(sent=1234.5))
        assert json.loads(ws.recv()) == {"goal": [0.0] * 4, "engaged": False, "recording": "unknown", "sent": 1234.5}
        source.recording = "recording"  # teleop_node sets it from /recorder/status
        ws.send(frame())
        assert json.loads(ws.recv())["recording"] == "recording"


def test_the_lan_address_as_a_qr_code_decodes_to_the_url():
    import cv2

    from vital_nodes.teleop import qr_text

    url = "https://192.0.2.2:8765/?token=abc123"
    rows = qr_text(url).rstrip("\n").split("\n")
    # each character is two modules, top and bottom; the glyphs are the light ones (a dark terminal)
    halves = {"█": (1, 1), "▀": (1, 0), "▄": (0, 1), " ": (0, 0), "\xa0": (0, 0)}
    light = np.array([[halves[c][k] for c in row] for row in rows for k in (0, 1)], np.uint8)
    image = cv2.resize(light * 255, None, fx=8, fy=8, interpolation=cv2.INTER_NEAREST)
    image = cv2.copyMakeBorder(image, 40, 40, 40, 40, cv2.BORDER_CONSTANT, value=255)
    assert cv2.QRCodeDetector().detectAndDecode(image)[0] == url


def test_bench_vr_measures_the_server_and_the_path_to_the_goal_topic(tmp_path, monkeypatch):
    from vital_nodes.bench_vr import accepted_rate, event_to_goal

    monkeypatch.setenv("VITAL_CONFIG", str(tmp_path))  # the server's certificate, made for the run
    capped = accepted_rate(1.5, max_rate_hz=50.0)
    windows = int(np.ceil(capped["seconds"]))  # at most 50 in each second since the first message
    assert capped["sent"] > 100 and 50 <= capped["accepted"] <= 50 * windows
    assert capped["answered_per_s"] > capped["accepted_per_s"] > 0  # the rest were answered with refusals
    latency = event_to_goal(rate_hz=20.0, events=4, frame_hz=50.0)  # sim_node and teleop_node as processes
    assert latency["n"] == 4 and 0 < latency["p50"] <= latency["p95"]
