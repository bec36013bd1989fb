"""The VR page (vital_nodes/webxr.html) in a real browser: Debian's chromium, headless, driven by
Playwright, loads the page over HTTPS and drives the controls through its desk mode (mouse and
keyboard; no XR device exists here). Against the VR server alone, then through the ROS graph into a
recorded episode."""

import json
import shutil
import time

import numpy as np
import pytest

from vital.io import bags
from vital.io import topics as t
from vital_nodes.teleop import VrSource, free_port

from ros_procs import assert_teleoperated_episode, node, stop, wait_for

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    assert CHROMIUM, "no chromium: `make test` installs Debian's (make browser-deps)"
    with sync_playwright() as playwright:
        # --no-sandbox: chromium's sandbox refuses to run as root, as tests here do
        chromium = playwright.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        yield chromium
        chromium.close()


@pytest.fixture
def server(tmp_path, monkeypatch):
    monkeypatch.setenv("VITAL_CONFIG", str(tmp_path / "config"))
    source = VrSource(port=0)  # HTTPS with the certificate it makes (the page does not trust it: see open_page)
    yield source
    source.close()


def open_page(browser, url: str):
    """A fresh browser context (its own cookies and focus) with the page loaded and connected. It accepts
    the self-signed certificate as an operator does once on a headset."""
    page = browser.new_context(ignore_https_errors=True).new_page()
    page.goto(url)
    wait_text(page, "connection", "connected")
    return page


def wait_text(page, cell: str, start: str, timeout_s: float = 20.0) -> None:
    page.wait_for_function(f"document.getElementById('{cell}').textContent.startsWith({json.dumps(start)})",
                           timeout=timeout_s * 1000)


def test_desk_mode_drives_the_controls_and_shows_the_round_trip(browser, server):
    page = open_page(browser, server.url)
    page.click("#desk")
    page.click("#start")
    page.keyboard.down(" ")  # the clutch, held
    for key in "www":
        page.keyboard.press(key)  # 3 x 5 mm forward
    page.keyboard.press("g")  # close the gripper
    wait_for(lambda: np.isclose(server.latest.position[0], 0.015), 10, "three key presses to reach the server")
    sample = server.sample()
    assert sample.clutch and sample.trigger == 1.0 and sample.buttons == ["start"]
    page.keyboard.up(" ")
    page.click("#success")
    wait_for(lambda: not server.latest.clutch, 10, "the released clutch to reach the server")
    assert server.sample().buttons == ["a"]
    wait_for(lambda: "ms round trip (median of" in page.inner_text("#latency"), 10, "the page to show its latency")
    assert page.evaluate("window.vital.stats.refusals") == 0

    # the mouse: a drag on the pad holds the clutch and moves in x / y (up the screen = +x)
    box = page.locator("#pad").bounding_box()
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(cx, cy)
    page.mouse.down()
    page.mouse.move(cx - 40, cy - 60, steps=10)  # 60 px up, 40 px left: +3 cm x, +2 cm y
    wait_for(lambda: np.allclose(server.latest.position[:2], [0.045, 0.02]) and server.latest.clutch, 10,
             "the drag to reach the server")
    page.mouse.up()
    wait_for(lambda: not server.latest.clutch, 10, "the mouse button's release to reach the server")


def test_the_page_losing_focus_releases_the_clutch(browser, server):
    page = open_page(browser, server.url)
    page.click("#desk")
    page.keyboard.down(" ")
    page.keyboard.press("w")
    wait_for(lambda: server.latest.clutch, 10, "the clutch to reach the server")
    page.evaluate("window.dispatchEvent(new Event('blur'))")  # the operator switched windows
    wait_for(lambda: not server.latest.clutch, 10, "the page to release the clutch")
    # still streaming (no deadman silence): the release came from the page, and holds while away
    received = server.received_at
    time.sleep(0.3)
    assert server.received_at > received and not server.sample().clutch
    page.keyboard.press("w")  # back: a key brings the focus back, but the clutch needs a new press
    time.sleep(0.3)
    assert not server.latest.clutch
    page.keyboard.down(" ")
    wait_for(lambda: server.latest.clutch, 10, "a new clutch press to engage again")


def test_a_second_page_is_told_busy_and_can_take_over(browser, server):
    first = open_page(browser, server.url)
    first.click("#desk")
    wait_text(first, "connection", "connected, operating")
    second = open_page(browser, server.url)
    second.click("#desk")
    wait_text(second, "connection", "busy: another operator has the controls")
    assert second.is_visible("#takeover")
    second.click("#takeover")
    wait_text(second, "connection", "connected, operating")
    wait_text(first, "connection", "taken over by another client")


def test_a_lan_page_passes_its_token_to_the_socket(browser):
    source = VrSource(host="0.0.0.0", port=0, tls=False)
    try:
        assert source.url.endswith(f":{source.port}/?token={source.token}")  # this machine's LAN address
        page = open_page(browser, f"http://127.0.0.1:{source.port}/?token={source.token}")
        page.click("#desk")
        wait_text(page, "connection", "connected, operating")
        bare = browser.new_context().new_page()
        response = bare.goto(f"http://127.0.0.1:{source.port}/")
        assert response.status == 403 and "a valid ?token= is required" in bare.content()
    finally:
        source.close()


def test_the_page_in_chromium_teleoperates_the_sim_into_a_recorded_episode(browser, tmp_path, monkeypatch):
    """sim_node, recorder_node and teleop_node as processes; the page clutches, moves the arm 15 mm,
    closes the gripper and presses start and success: the recorder's episode holds that motion."""
    port = free_port()
    monkeypatch.setenv("VITAL_CONFIG", str(tmp_path / "config"))
    topics = [t.JOINT_STATES, t.EE_POSE, t.GRIPPER_STATES, t.GOAL_POSE, t.GOAL_WIDTH]
    sim = node("sim_node", "task:=usb_plug")
    recorder = node("recorder_node", f"out:={tmp_path / 'bags'}", "operator:=vr",
                    "topics:=[" + ",".join(f"'{x}'" for x in topics) + "]")
    teleop = node("teleop_node", "operator:=vr", f"vr_port:={port}")
    episode = tmp_path / "bags" / "usb_plug" / "episode_0000"

    def page_up():
        try:
            return open_page(browser, f"https://localhost:{port}/")
        except Exception:  # noqa: BLE001 - not serving yet (playwright raises its own errors)
            return None

    deadline = time.monotonic() + 90
    while (page := page_up()) is None and time.monotonic() < deadline:
        time.sleep(1.0)
    assert page is not None, "teleop_node's page did not load within 90 s"
    page.click("#desk")
    wait_text(page, "recording", "idle", 90)  # the recorder's status, through teleop_node
    # the goal anchored at the arm once teleop_node has its pose
    page.wait_for_function("document.getElementById('goal').textContent.split(',').some((v) => +v !== 0)",
                           timeout=90_000)

    def click_until(button, done, what):  # an event sent before the recorder discovered teleop_node is lost
        deadline = time.monotonic() + 60
        while not done() and time.monotonic() < deadline:
            page.click(button)
            time.sleep(1.0)
        assert done(), f"timed out waiting for {what}"

    click_until("#start", lambda: list(episode.glob("*.mcap")), "the page's start to open an episode")
    wait_text(page, "recording", "recording", 30)
    page.keyboard.down(" ")
    time.sleep(0.5)
    for key in "www":
        page.keyboard.press(key)
        time.sleep(0.2)
    page.keyboard.press("g")
    time.sleep(1.5)
    wait_text(page, "clutch", "engaged")
    page.keyboard.up(" ")
    time.sleep(0.5)
    click_until("#success", lambda: bags.is_finished(episode), "the page's success to finish the episode")
    wait_text(page, "recording", "idle", 30)
    stop(teleop, recorder, sim)

    assert_teleoperated_episode(episode, "vr")
