"""USB plugging: pull a USB-A plug from its holder and insert it into the last port of a hub.

Holder and hub stand at fixed positions, as in the paper. What makes the task need feedback:
- the port fits the plug's 12 x 4.5 mm shell with 0.3 mm total clearance; a 1.2 mm rounded rim
  (the lead-in of the port's metal shell) and the arm's compliance guide in a plug that arrives
  within about 1.5 mm, anything further off lands on the rim or the hub face and jams;
- as the plug leaves the holder it slips in the fingers by an amount drawn per episode (up to
  5 mm sideways and 3 mm along its axis), so where the hand must go depends on where the plug
  sits in it, which only the wrist camera and the finger's tactile sensor can tell.
Measured with the scripted operators (`vital bench operators`, docs/benchmarks.md): with feedback
the task succeeds under the paper's 2.5 mm goal noise; without feedback after the grasp about half
the episodes fail.
"""

from __future__ import annotations

import mujoco
import numpy as np

from ..scene import box
from .base import Outcome, Task, free_joint_qpos, free_joint_qvel, pose, tilt

SHELL = np.array([0.006, 0.00225, 0.006])      # half sizes of the plug's metal shell (12 x 4.5 x 12 mm)
HOUSING = np.array([0.0065, 0.004, 0.012])     # half sizes of the moulded housing the fingers hold
# Three grip ridges on each broad face of the housing (0.3 mm high, 1 mm wide, over its upper 16 mm):
# the GelSight sees them as stripes whose position and ends show where the plug sits in the hand.
RIDGE_X = (-0.004, 0.0, 0.004)
RIDGE = np.array([0.0005, 0.00015, 0.008])
CLEARANCE = 0.0003                             # port opening minus shell, total (m)
PORT = SHELL[:2] + CLEARANCE / 2               # half sizes of the port opening
PORT_DEPTH = 0.012
RIM = 0.0012                                   # radius of the rounded rim around the target port
HUB_POS = np.array([0.56, -0.10])
HUB = np.array([0.045, 0.0175, 0.011])         # half sizes; hub top at z = 0.022
HUB_TOP = 2 * HUB[2]
PORT_X = np.array([-0.024, -0.008, 0.008, 0.024])  # port centres along the hub; the last one is the target
TARGET_PORT = np.array([HUB_POS[0] + PORT_X[-1], HUB_POS[1], HUB_TOP])
HOLDER_POS = np.array([0.42, 0.12])
HOLDER = np.array([0.015, 0.012, 0.007])       # half sizes; holder top at z = 0.014
HOLDER_TOP = 2 * HOLDER[2]
SLOT = SHELL[:2] + 0.0005                      # holder slot: 1 mm clearance, loose on purpose
SLOT_DEPTH = 0.010
TIP_BELOW_CENTRE = HOUSING[2] + 2 * SHELL[2]   # plug tip below the housing centre (plug body origin)
SUCCESS_DEPTH = 0.7 * PORT_DEPTH               # shell this deep in the port counts as plugged in
SLIP_X = 0.005                                 # in-hand slip drawn from U(-SLIP_X, SLIP_X) along x
SLIP_Z = 0.003                                 # and U(-SLIP_Z, 0) along the plug axis (it slides down)

PLASTIC = dict(friction="0.8 0.01 0.001")
METAL = dict(friction="0.3 0.005 0.0001")


def _pocket(centre_xy, half_xy, outer_half_xy, z0, z1, rgba, prefix) -> list[str]:
    """Four boxes between z0 and z1 that leave a rectangular pocket open around ``centre_xy``."""
    cx, cy = centre_xy
    (ax, ay), (bx, by) = half_xy, outer_half_xy
    zc, hz = (z0 + z1) / 2, (z1 - z0) / 2
    return [
        box(f"{prefix}_py", (cx, cy + (ay + by) / 2, zc), (bx, (by - ay) / 2, hz), rgba),
        box(f"{prefix}_ny", (cx, cy - (ay + by) / 2, zc), (bx, (by - ay) / 2, hz), rgba),
        box(f"{prefix}_px", (cx + (ax + bx) / 2, cy, zc), ((bx - ax) / 2, ay, hz), rgba),
        box(f"{prefix}_nx", (cx - (ax + bx) / 2, cy, zc), ((bx - ax) / 2, ay, hz), rgba),
    ]


def _hub_geoms() -> list[str]:
    grey, dark = (0.2, 0.2, 0.22, 1), (0.03, 0.03, 0.03, 1)
    floor = HUB_TOP - PORT_DEPTH
    geoms = [box("hub_base", (0, 0, floor / 2), (HUB[0], HUB[1], floor / 2), grey, **METAL)]
    # the port layer: two strips along the hub, separators between the openings
    zc, hz = (floor + HUB_TOP) / 2, PORT_DEPTH / 2
    strip = (HUB[1] - PORT[1]) / 2
    geoms += [box(f"hub_strip{s}", (0, s * (PORT[1] + strip), zc), (HUB[0], strip, hz), grey, **METAL)
              for s in (1, -1)]
    edges = [-HUB[0]] + [e for x in PORT_X for e in (x - PORT[0], x + PORT[0])] + [HUB[0]]
    for i, (a, b) in enumerate(zip(edges[::2], edges[1::2])):
        geoms.append(box(f"hub_sep{i}", ((a + b) / 2, 0, zc), ((b - a) / 2, PORT[1], hz), grey, **METAL))
    # dark port floors, visual only, so cameras see the openings
    geoms += [box(None, (x, 0, floor + 0.0002), (PORT[0], PORT[1], 0.0002), dark, contype=0,
                  conaffinity=0) for x in PORT_X]
    # rounded metal rim around the target port: its inner tangent lines up with the opening
    x, ax, ay = PORT_X[-1], PORT[0] + RIM, PORT[1] + RIM
    rim = 'type="capsule" class="prop" size="{r}" fromto="{} {} {z} {} {} {z}" rgba="0.75 0.75 0.78 1" friction="0.3 0.005 0.0001"'
    for s in (1, -1):
        geoms.append(f'<geom name="rim_y{s:+d}" ' + rim.format(x - ax, s * ay, x + ax, s * ay, r=RIM, z=HUB_TOP) + "/>")
        geoms.append(f'<geom name="rim_x{s:+d}" ' + rim.format(x + s * ax, -ay, x + s * ax, ay, r=RIM, z=HUB_TOP) + "/>")
    return geoms


def _holder_geoms() -> list[str]:
    wood = (0.55, 0.35, 0.2, 1)
    floor = HOLDER_TOP - SLOT_DEPTH
    return [box("holder_base", (0, 0, floor / 2), (HOLDER[0], HOLDER[1], floor / 2), wood, **PLASTIC),
            *_pocket((0, 0), SLOT, HOLDER[:2], floor, HOLDER_TOP, wood, "holder")]


def _plug_geoms() -> list[str]:
    shell_z = -(HOUSING[2] + SHELL[2])
    # ridges touch only the finger pads (collision bit 2, see assets/panda.xml), which keeps
    # contact counts and the physics cost down
    ridges = [box(None, (x, side * (HOUSING[1] + RIDGE[1]), HOUSING[2] - RIDGE[2]), RIDGE,
                  (0.12, 0.12, 0.13, 1), mass=0, contype=2, conaffinity=2, **PLASTIC)
              for x in RIDGE_X for side in (1, -1)]
    return [
        box("plug_housing", (0, 0, 0), HOUSING, (0.08, 0.08, 0.09, 1), density=1200, **PLASTIC),
        *ridges,
        box("plug_shell", (0, 0, shell_z), SHELL, (0.8, 0.8, 0.82, 1), density=3000, **METAL),
        '<geom type="capsule" fromto="0 0 0.012 0 0.004 0.05" size="0.0025" rgba="0.1 0.1 0.1 1" '
        'contype="0" conaffinity="0" mass="0"/>',
        f'<site name="plug_tip" pos="0 0 {-TIP_BELOW_CENTRE:.6g}" size="0.001" group="4"/>',
    ]


class UsbPlug(Task):
    name = "usb_plug"
    start_tcp = np.array([0.47, 0.0, 0.20])

    def props_xml(self) -> str:
        hub = "\n      ".join(_hub_geoms())
        holder = "\n      ".join(_holder_geoms())
        plug = "\n      ".join(_plug_geoms())
        plug_z = HOLDER_TOP - SLOT_DEPTH + TIP_BELOW_CENTRE
        return f"""
  <worldbody>
    <body name="hub" pos="{HUB_POS[0]} {HUB_POS[1]} 0">
      {hub}
    </body>
    <body name="holder" pos="{HOLDER_POS[0]} {HOLDER_POS[1]} 0">
      {holder}
    </body>
    <body name="plug" pos="{HOLDER_POS[0]} {HOLDER_POS[1]} {plug_z:.6g}">
      <freejoint/>
      {plug}
    </body>
  </worldbody>"""

    def bind(self, model: mujoco.MjModel) -> None:
        super().bind(model)
        self.plug = model.body("plug").id
        self.plug_qpos = free_joint_qpos(model, "plug")
        self.plug_qvel = free_joint_qvel(model, "plug")
        self.tip = model.site("plug_tip").id
        self.home_qpos = model.qpos0[self.plug_qpos].copy()

    def randomise(self, data: mujoco.MjData, rng: np.random.Generator) -> None:
        data.qpos[self.plug_qpos] = self.home_qpos
        data.qvel[self.plug_qvel] = 0.0
        self.slip = np.array([rng.uniform(-SLIP_X, SLIP_X), 0.0, rng.uniform(-SLIP_Z, 0.0)])
        self.slipped = False

    def after_step(self, data: mujoco.MjData) -> None:
        # The plug slides in the fingers once, as friction in the holder lets go of it.
        if not self.slipped and data.site_xpos[self.tip][2] > HOLDER_TOP + 0.006 and self.grasped(data, self.plug):
            data.qpos[self.plug_qpos][:3] += self.slip
            self.slipped = True
            mujoco.mj_forward(self.model, data)

    def in_holder(self, data: mujoco.MjData) -> bool:
        tip = data.site_xpos[self.tip]
        return bool(np.linalg.norm(tip[:2] - HOLDER_POS) < 0.004 and tip[2] < HOLDER_TOP + 0.002)

    def judge(self, data: mujoco.MjData) -> Outcome:
        tip = data.site_xpos[self.tip]
        depth = HUB_TOP - tip[2]
        lateral = np.linalg.norm(tip[:2] - TARGET_PORT[:2])
        upright = tilt(data.xmat[self.plug]) < np.deg2rad(10)
        if depth >= SUCCESS_DEPTH and lateral < 0.001 and upright:
            return Outcome(success=True, reason="plugged in")
        if not self.grasped(data, self.plug) and not self.in_holder(data):
            where = "on the hub" if depth > -0.01 and np.abs(tip[:2] - HUB_POS).max() < 0.05 else "away"
            return Outcome(unrecoverable=True, reason=f"dropped plug ({where})")
        return Outcome()

    def milestones(self, data: mujoco.MjData) -> dict[str, bool]:
        """lifted: held clear of the holder; at_port: tip within 3 mm of the port's axis and 5 mm of
        the hub top (where the rim and compliance can guide it in); plugged: success."""
        tip = data.site_xpos[self.tip]
        held = self.grasped(data, self.plug)
        return {"lifted": bool(held and tip[2] > HOLDER_TOP + 0.01),
                "at_port": bool(held and np.linalg.norm(tip[:2] - TARGET_PORT[:2]) < 0.003 and tip[2] < HUB_TOP + 0.005),
                "plugged": bool(self.judge(data).success)}

    def objects(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        return {"plug": pose(data, self.plug), "plug_tip": data.site_xpos[self.tip].copy(),
                "target_port": TARGET_PORT.copy(), "holder": np.array([*HOLDER_POS, HOLDER_TOP])}
