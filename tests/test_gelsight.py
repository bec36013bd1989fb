"""Physical sanity of the simulated GelSight, on the real Panda and MuJoCo contacts.

A fixed 6 mm sphere (or the tasks' real props) is pressed against the left finger's gel with the
impedance controller; the sensor must respond as a gel would.
"""

import mujoco
import numpy as np
import pytest

from sim_bridge import Lab, LabConfig
from sim_bridge.controller import CartesianImpedance, ImpedanceGains
from sim_bridge.gelsight import (HEIGHT, MARKER_COLS, MARKER_ROWS, PADS, WIDTH, GelPad, GelSight, lab_preview, make_pad,
                                 tent_weights)
from sim_bridge.operators import make_operator
from sim_bridge.scene import build_model

SPHERE = np.array([0.5, 0.0, 0.15])
RADIUS = 0.006
PAD_ABOVE_TCP = 0.0114


class Probe:
    """The bench with a fixed sphere; the hand is driven so the left gel presses on it."""

    def __init__(self, pad="train", seed=0):
        props = (f'<worldbody><body name="probe" pos="{SPHERE[0]} {SPHERE[1]} {SPHERE[2]}">'
                 f'<geom type="sphere" size="{RADIUS}" class="prop"/></body></worldbody>')
        self.model = build_model(props, "probe")
        self.data = mujoco.MjData(self.model)
        mujoco.mj_resetDataKeyframe(self.model, self.data, self.model.key("home").id)
        mujoco.mj_forward(self.model, self.data)
        # a stiff rig, so that commanded presses become forces of several newtons
        self.controller = CartesianImpedance(self.model, self.data, ImpedanceGains(translational_stiffness=2000.0))
        self.controller.reset()
        self.data.ctrl[self.model.actuator("gripper").id] = 0.08
        self.sensor = GelSight(self.model)
        self.sensor.reset(make_pad(pad), seed)
        # the left gel faces world +y and sits width / 2 = 4 cm on the -y side of the TCP
        self.goto(0.0, along=0.0, up=0.0, seconds=2.0)

    def goto(self, press, along=0.0, up=0.0, seconds=1.0):
        """Gel face ``press`` m into the sphere; contact ``along`` m toward the fingertip and
        ``up`` m along world x on the pad."""
        goal = np.array([SPHERE[0] - up, SPHERE[1] - RADIUS + press + 0.04, SPHERE[2] - PAD_ABOVE_TCP + along])
        self.controller.set_goal(goal)
        for _ in range(int(seconds * 1000)):
            mujoco.mj_step1(self.model, self.data)
            self.controller.apply()
            mujoco.mj_step2(self.model, self.data)
        mujoco.mj_forward(self.model, self.data)
        return self.sensor.update(self.data)


def imprint(frame, threshold=0.5):
    depth = frame[..., 0]
    mask = depth > threshold
    rows, cols = np.nonzero(mask)
    weights = depth[mask]
    return {"area": int(mask.sum()), "peak": float(depth.max()), "shape": depth / depth.max(),
            "centroid": np.array([np.average(cols, weights=weights), np.average(rows, weights=weights)])}


def test_untouched_pad_stays_within_its_noise_floor():
    with Lab(LabConfig(render=False)) as lab:
        for pad in PADS:
            frame = lab.reset("cube_stack", seed=4, pad=pad)["tactile"]
            assert frame.shape == (HEIGHT, WIDTH, 3) and frame.dtype == np.float32
            floor = make_pad(pad).noise_floor()
            assert np.all(np.abs(frame).reshape(-1, 3).max(axis=0) <= floor), pad


def test_pressing_harder_gives_a_larger_and_wider_imprint():
    probe = Probe()
    imprints, forces = [], []
    for press in (0.0005, 0.001, 0.002, 0.004):
        imprints.append(imprint(probe.goto(press)))
        forces.append(probe.sensor.normal_force)
    assert all(a < b for a, b in zip(forces, forces[1:])), forces
    assert all(a["peak"] < b["peak"] for a, b in zip(imprints, imprints[1:])), imprints
    assert all(a["area"] < b["area"] for a, b in zip(imprints, imprints[1:])), imprints


@pytest.mark.parametrize("along, up, axis, sign", [
    (0.003, 0.0, 0, 1),    # toward the fingertip: image x grows
    (-0.003, 0.0, 0, -1),
    (0.0, 0.003, 1, -1),   # along the pad's x (world x): image y shrinks
    (0.0, -0.003, 1, 1),
])
def test_imprint_follows_where_the_object_touches(along, up, axis, sign):
    probe = Probe()
    centre = imprint(probe.goto(0.002))["centroid"]
    probe.goto(-0.004)  # lift off, move, press again: no dragging along the gel
    probe.goto(-0.004, along=along, up=up)
    moved = imprint(probe.goto(0.002, along=along, up=up))["centroid"]
    shift = moved - centre
    expected_px = 3.0 / 0.0634
    assert sign * shift[axis] > 0.6 * expected_px, shift
    assert abs(shift[1 - axis]) < 0.2 * expected_px, shift


def test_tangential_pull_gives_shear_along_the_pull_and_a_static_load_keeps_it():
    probe = Probe()
    probe.goto(0.003)
    rest = probe.sensor.shear.copy()
    # drag the hand up (world +z): the sphere rubs toward the fingertip, i.e. image +x
    frame = probe.goto(0.003, along=0.002, seconds=0.6)
    strain = frame[..., 1:].reshape(-1, 2)
    mean = strain[np.abs(strain).sum(axis=1) > 0.2].mean(axis=0)
    assert mean[0] > 1.0 and abs(mean[1]) < 0.5 * mean[0], mean
    # hold that sideways load: the shear stays
    held = [probe.goto(0.003, along=0.002, seconds=0.3)[..., 1].max() for _ in range(4)]
    assert min(held) > 1.0, held
    assert probe.sensor.shear[0] > rest[0]
    # let go: no contact, no shear
    frame = probe.goto(-0.01)
    assert np.all(np.abs(frame[..., 1:]) <= make_pad("train").noise_floor()[1:])


def test_pads_differ_on_the_same_contact_and_each_is_reproducible():
    frames = {}
    for pad in ("train", "test", "train"):
        probe = Probe(pad=pad, seed=3)
        frames.setdefault(pad, []).append(probe.goto(0.002))
    train, again = frames["train"]
    assert np.array_equal(train, again)
    test = frames["test"][0]
    assert np.abs(train[..., 0] - test[..., 0]).mean() > 0.1
    assert abs(imprint(train)["peak"] - imprint(test)["peak"]) > 0.3


def grasp_imprint(lab, task, seed, slip_x=None):
    lab.reset(task, seed)
    if slip_x is not None:
        lab.task.slip = np.array([slip_x, 0.0, -0.001])
    operator = make_operator(task, seed)
    obs = None
    while operator.phase != "transfer":
        obs, _ = lab.step(operator.act(lab.privileged_state()))
    return obs["tactile"]


def test_plug_in_hand_offset_moves_its_imprint():
    with Lab(LabConfig(render=False)) as lab:
        a = imprint(grasp_imprint(lab, "usb_plug", 5, slip_x=-0.001), threshold=2.0)
        b = imprint(grasp_imprint(lab, "usb_plug", 5, slip_x=0.001), threshold=2.0)
        cube = imprint(grasp_imprint(lab, "cube_stack", 5), threshold=2.0)
        rect = imprint(grasp_imprint(lab, "rect_stack", 5), threshold=2.0)
    shift = a["centroid"] - b["centroid"]
    # 2 mm along world x is 31.5 px along image y (image y = -pad x)
    assert 20 < shift[1] < 40, shift
    # the blocks' flat faces cover the whole sensing area evenly; the plug's ridged housing does not
    assert cube["area"] > 0.9 * HEIGHT * WIDTH and rect["area"] > 0.9 * HEIGHT * WIDTH
    for block in (cube, rect):
        assert np.abs(a["shape"] - block["shape"]).mean() > 0.15


def test_markers_and_dense_field():
    weights = tent_weights(np.array([10.0, 30.0, 50.0]), 60)
    assert np.allclose(weights.sum(axis=1), 1.0)
    assert np.allclose(weights[29], [0.025, 0.95, 0.025]) or np.allclose(weights[30], [0, 1, 0], atol=0.05)
    probe = Probe()
    probe.goto(0.003)
    frame = probe.goto(0.003, along=0.002, seconds=0.6)
    markers = probe.sensor.markers
    assert markers.shape == (MARKER_ROWS, MARKER_COLS, 2)
    # the dense map passes through the markers where they sit
    xs, ys = probe.sensor.marker_xs, probe.sensor.marker_ys
    r, c = 3, 4
    assert np.isclose(frame[int(ys[r]), int(xs[c]), 1], markers[r, c, 0], atol=0.2)


def test_lab_preview_follows_the_authors_formula():
    tactile = np.zeros((2, 2, 3), np.float32)
    tactile[0, 0] = (10.0, 0.0, 0.0)     # deep: white
    tactile[0, 1] = (5.0, 30.0, 0.0)     # strain x: toward yellow-red (a > 0)
    tactile[1, 1] = (5.0, 0.0, -30.0)    # strain y negative: blue (b < 0)
    rgb = lab_preview(tactile)
    assert rgb.dtype == np.uint8 and tuple(rgb[0, 0]) == (255, 255, 255)
    assert tuple(rgb[1, 0]) == (0, 0, 0)
    assert rgb[0, 1, 0] > rgb[0, 1, 1] and rgb[1, 1, 2] > rgb[1, 1, 0]


def test_bad_pad_names_and_values():
    with pytest.raises(ValueError, match="valid pads: train, test"):
        make_pad("worn-out")
    with pytest.raises(ValueError, match="GelPad.gain"):
        GelPad("x", gain=-1.0)
    with Lab(LabConfig(render=False)) as lab, pytest.raises(ValueError, match="valid pads"):
        lab.reset("usb_plug", seed=0, pad="blue")


def test_mirror_lab_reproduces_the_tactile_stream():
    with Lab(LabConfig(render=False)) as sim, Lab(LabConfig(render=False)) as mirror:
        sim.reset("usb_plug", seed=2, pad="test")
        mirror.reset("usb_plug", seed=2, pad="test")
        operator = make_operator("usb_plug", 2)
        for _ in range(80):
            obs, _ = sim.step(operator.act(sim.privileged_state()))
            mirror.load_state(sim.physics_state())
            assert np.array_equal(mirror.observe()["tactile"], obs["tactile"])
        assert obs["tactile"][..., 0].max() > 2.0  # the plug is held by then
