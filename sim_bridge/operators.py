"""Scripted operators: the stand-in for the paper's human VR teleoperator.

An operator reads privileged state (``Lab.privileged_state()``) at 10 Hz and answers with a goal
state (x, y, z, gripper width), as the VR pipeline does. Each works through phases toward targets
computed from object poses, moving its goal like a hand would: a per-episode speed, a slow-in near
targets, a little tremor, approach points that miss by a few millimetres and are corrected on the
way down, and short pauses. It closes the loop on what it sees, so a plug that slipped in the
fingers or a jammed insertion gets corrected.

The gripper follows a VR trigger: pulled over a few frames at a per-episode speed, starting a
per-episode distance before the fingers reach the grasp point, and let go likewise; the width goal
does not jump from open to closed the frame before contact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .lab import perturb_goal
from .tasks import usb_plug as usb

PAD_ABOVE_TCP = 0.0114  # m: finger pad centre above the TCP when the gripper points down


@dataclass
class Style:
    """Per-episode variation of one operator."""

    speed: float          # m per 10 Hz step when far from the target
    tremor: float         # m, std of the goal's jitter per step
    approach_miss: float  # m, std of the xy error of approach points
    pause_prob: float     # chance per phase change of a short pause
    trigger_frames: float  # frames a full pull (or release) of the trigger takes
    grasp_lead: float     # m: the pull starts when the hand is this far from the grasp point

    @classmethod
    def draw(cls, rng: np.random.Generator) -> Style:
        style = cls(speed=rng.uniform(0.005, 0.009), tremor=rng.uniform(0.0001, 0.0003),
                    approach_miss=rng.uniform(0.002, 0.006), pause_prob=rng.uniform(0.3, 0.7),
                    trigger_frames=0.0, grasp_lead=0.0)
        # drawn after the others so that every episode's motion is the one it had before triggers
        style.trigger_frames, style.grasp_lead = rng.uniform(3.0, 9.0), rng.uniform(0.0015, 0.008)
        return style


class ScriptedOperator:
    """Base: a goal that moves toward the current phase's target; subclasses define the phases."""

    task = ""

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.style = Style.draw(self.rng)
        self.phase = "start"
        self.phase_steps = 0
        self.goal: np.ndarray | None = None
        self.width: float | None = None
        self.pause = 0
        self.held = 0  # frames the trigger has been fully pulled during the grasp

    def act(self, state: dict) -> np.ndarray:
        if self.goal is None:
            self.goal = state["goal"][:3].copy()
        self.phase_steps += 1
        target, width, speed = self.plan(state)
        if self.width is None:
            self.width = width  # the trigger starts where the first phase wants it
        if self.pause > 0:
            self.pause -= 1
        else:
            self._move(target, speed)
            self._squeeze(width)
        return np.array([*self.goal, self.width])

    def _squeeze(self, width: float) -> None:
        """Move the width goal toward ``width`` as a trigger moves: a full stroke (this task's open
        width) in ``style.trigger_frames`` frames."""
        rate = self.stroke / self.style.trigger_frames
        self.width = float(self.width + np.clip(width - self.width, -rate, rate))

    @property
    def closed(self) -> bool:
        """The trigger is fully pulled."""
        return self.width is not None and self.width <= 1e-9

    @property
    def stroke(self) -> float:
        """m: the width of a fully released trigger (the widest the operator opens for this task)."""
        raise NotImplementedError

    def plan(self, state: dict) -> tuple[np.ndarray, float, float]:
        """(target position, gripper width, speed scale) for this step; may change phase."""
        raise NotImplementedError

    def enter(self, phase: str) -> None:
        self.phase, self.phase_steps = phase, 0
        if self.rng.random() < self.style.pause_prob:
            self.pause = int(self.rng.integers(2, 9))

    def miss(self) -> np.ndarray:
        """An approach error in xy, drawn once per approach."""
        return np.array([*self.rng.normal(0.0, self.style.approach_miss, 2), 0.0])

    def _move(self, target: np.ndarray, speed: float) -> None:
        delta = target - self.goal
        dist = np.linalg.norm(delta)
        step = min(self.style.speed * speed, 0.5 * dist)  # slow in as the hand nears the target
        if dist > 1e-9:
            self.goal = self.goal + delta * (step / dist)
        self.goal = self.goal + self.rng.normal(0.0, self.style.tremor, 3)

    @staticmethod
    def near(a: np.ndarray, b: np.ndarray, tol: float) -> bool:
        return bool(np.linalg.norm(np.asarray(a) - np.asarray(b)) < tol)


class UsbPlugOperator(ScriptedOperator):
    """Grasp the plug's housing, pull it out, carry it over the last port, align by sight, insert."""

    task = "usb_plug"
    GRASP_ABOVE_CENTRE = 0.004  # pad centre this far above the housing centre
    OPEN = 0.025

    def __init__(self, seed: int) -> None:
        super().__init__(seed)
        self.style.speed *= 0.85  # people move a cable more carefully than a block

    @property
    def stroke(self) -> float:
        return self.OPEN

    def plan(self, state):
        ee, objs = state["ee_pos"], state["objects"]
        plug, tip, port = objs["plug"][:3], objs["plug_tip"], objs["target_port"]
        grasp = plug + np.array([0.0, 0.0, self.GRASP_ABOVE_CENTRE - PAD_ABOVE_TCP])
        tip_offset = tip - ee  # where the plug tip sits relative to the TCP (includes the slip)

        if self.phase == "start":
            self.approach = self.miss()
            self.enter("approach")
        if self.phase == "approach":
            target = grasp + self.approach + [0, 0, 0.05]
            if self.near(ee, target, 0.004):
                self.enter("descend")
            return target, self.OPEN, 1.0
        if self.phase == "descend":
            if self.near(ee, grasp, self.style.grasp_lead):
                self.enter("close")
            return grasp, self.OPEN, 0.5
        if self.phase == "close":  # pull the trigger while the hand settles on the grasp point
            self.held = self.held + 1 if self.closed else 0
            if self.held > 3:
                self.lift_to = self.goal + [0, 0, 0.07]
                self.enter("lift")
            return grasp, 0.0, 0.5
        if self.phase == "lift":
            target = self.lift_to
            if ee[2] > target[2] - 0.02:
                self.approach = self.miss() * 0.5
                self.enter("transfer")
            return target, 0.0, 0.6
        above = port - tip_offset  # TCP position that puts the tip at the port mouth
        if self.phase == "transfer":
            target = above + self.approach + [0, 0, 0.03]
            if self.near(ee, target, 0.004):
                self.enter("align")
            return target, 0.0, 1.0
        if self.phase == "align":
            # visual servoing: move the goal so the tip lines up with the port, 3 mm above it
            lateral = port[:2] - tip[:2]
            target = self.goal + np.array([*(0.6 * lateral), 0.0])
            target[2] = above[2] + 0.003
            aligned = np.linalg.norm(lateral) < 0.0004 and abs(tip[2] - port[2] - 0.003) < 0.0015
            if aligned or self.phase_steps > 15:  # a shaky hand tries anyway
                self.enter("insert")
            return target, 0.0, 0.2
        if self.phase == "insert":
            lateral = port[:2] - tip[:2]
            target = self.goal + np.array([*(0.5 * lateral), 0.0])
            # press toward the port floor, but never more than 4 mm ahead of the hand (about 8 N)
            target[2] = max(above[2] - usb.PORT_DEPTH - 0.002, ee[2] - 0.004)
            depth = port[2] - tip[2]
            if self.phase_steps > 12 and depth < 0.002:  # jammed on the rim: back off and realign
                self.enter("align")
            return target, 0.0, 0.12
        raise AssertionError(self.phase)


class BlindUsbPlugOperator(UsbPlugOperator):
    """A baseline without feedback after the grasp: it carries the plug as if it still sat where it
    was grasped, so it never learns of the slip (used to show that the task needs feedback)."""

    task = "usb_plug_blind"

    def plan(self, state):
        objects = dict(state["objects"])
        if self.phase not in ("start", "approach", "descend", "close"):
            if not hasattr(self, "grasp_offset"):
                self.grasp_offset = objects["plug_tip"] - state["ee_pos"]
            objects["plug_tip"] = state["ee_pos"] + self.grasp_offset
        return super().plan({**state, "objects": objects})


class StackOperator(ScriptedOperator):
    """Grasp the top block near its top, lift clear, carry over the lower block, lower, release, retreat."""

    task = ""
    GRASP_BELOW_TOP = 0.015  # pad centre this far below the top block's top face (at most its centre)

    def __init__(self, seed: int) -> None:
        super().__init__(seed)
        self.open_width = 0.08  # until the first plan() sizes it to the top block

    @property
    def stroke(self) -> float:
        return self.open_width

    def plan(self, state):
        ee, objs = state["ee_pos"], state["objects"]
        top, bottom = objs["top"][:3], objs["bottom"][:3]
        top_half, bottom_half = objs["top_half"], objs["bottom_half"]
        grip_drop = min(self.GRASP_BELOW_TOP, top_half[2])
        pad_to_top_centre = top_half[2] - grip_drop  # top block centre below the pad centre
        grasp = top + np.array([0.0, 0.0, pad_to_top_centre - PAD_ABOVE_TCP])
        open_width = self.open_width = 2 * top_half[1] + 0.02
        # TCP that puts the held block's bottom face on the lower block's top face
        place = bottom + np.array([0.0, 0.0, bottom_half[2] + 2 * top_half[2] - grip_drop - PAD_ABOVE_TCP])
        held_offset = top - (ee + [0, 0, PAD_ABOVE_TCP])  # block centre relative to the pad centre
        place_xy = bottom[:2] - held_offset[:2]

        if self.phase == "start":
            self.approach = self.miss()
            self.enter("approach")
        if self.phase == "approach":
            target = grasp + self.approach + [0, 0, 0.06]
            if self.near(ee, target, 0.005):
                self.enter("descend")
            return target, open_width, 1.0
        if self.phase == "descend":
            if self.near(ee, grasp, max(self.style.grasp_lead, 0.002)):
                self.enter("close")
            return grasp, open_width, 0.5
        if self.phase == "close":  # pull the trigger while the hand settles on the grasp point
            self.held = self.held + 1 if self.closed else 0
            if self.held > 3:
                self.lift_xy = self.goal[:2].copy()
                self.enter("lift")
            return grasp, 0.0, 0.5
        clear = place[2] + 0.04
        if self.phase == "lift":
            target = np.array([*self.lift_xy, clear])
            if ee[2] > clear - 0.01:
                self.approach = self.miss() * 0.5
                self.enter("transfer")
            return target, 0.0, 0.8
        if self.phase == "transfer":
            target = np.array([*(place_xy + self.approach[:2]), clear])
            if self.near(ee, target, 0.004):
                self.enter("lower")
            return target, 0.0, 1.0
        if self.phase == "lower":
            # correct the remaining xy error while going down, slowing near contact
            target = np.array([*place_xy, place[2] + 0.001])
            if abs(ee[2] - target[2]) < 0.002 and self.near(ee[:2], place_xy, 0.0015):
                self.enter("release")
            return target, 0.0, 0.4 if ee[2] > place[2] + 0.02 else 0.15
        if self.phase == "release":  # let the trigger go, then wait a moment before moving away
            if self.width >= open_width - 1e-9 or self.phase_steps > self.style.trigger_frames + 5:
                self.enter("retreat")
            return self.goal.copy(), open_width, 1.0
        if self.phase == "retreat":
            return np.array([*self.goal[:2], clear + 0.03]), open_width, 0.5
        raise AssertionError(self.phase)


class RectStackOperator(StackOperator):
    task = "rect_stack"


class CubeStackOperator(StackOperator):
    task = "cube_stack"


OPERATORS: dict[str, type[ScriptedOperator]] = {
    cls.task: cls for cls in (UsbPlugOperator, RectStackOperator, CubeStackOperator)
}


def make_operator(task: str, seed: int, blind: bool = False) -> ScriptedOperator:
    """The scripted operator for ``task``; ``blind`` gives the no-feedback usb_plug baseline."""
    if blind:
        if task != "usb_plug":
            raise ValueError(f"the blind operator exists for usb_plug only, not {task!r}")
        return BlindUsbPlugOperator(seed)
    try:
        return OPERATORS[task](seed)
    except KeyError:
        raise ValueError(f"no scripted operator for task {task!r}; valid tasks: {', '.join(OPERATORS)}") from None


def run_episode(lab, task: str, seed: int, operator_seed: int | None = None, on_step=None,
                goal_noise: float = 0.0, blind: bool = False, pad: str = "train") -> dict:
    """Reset ``lab`` to (task, seed) and let the scripted operator work until done.

    ``goal_noise``: std (m) of Gaussian noise added to each goal position, as in the paper's
    evaluation (0.0025); drawn from its own generator seeded by ``seed``. ``on_step(obs, goal,
    info)`` is called after every step with the goal as sent. Returns a summary of the episode.
    """
    obs = lab.reset(task, seed, pad=pad)
    operator = make_operator(task, seed if operator_seed is None else operator_seed, blind=blind)
    noise = np.random.default_rng([seed, 2500])
    info = {"done": False}
    while not info["done"]:
        goal = perturb_goal(operator.act(lab.privileged_state()), goal_noise, noise)
        obs, info = lab.step(goal)
        if on_step is not None:
            on_step(obs, goal, info)
    return {"task": task, "seed": seed, "steps": info["step"], "success": info["success"],
            "unrecoverable": info["unrecoverable"], "reason": info["reason"]}
