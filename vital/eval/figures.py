"""Figures made from the simulated lab (the result figures of later stages join them here)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from sim_bridge import Lab, LabConfig  # noqa: E402
from sim_bridge.gelsight import MM_PER_PIXEL, lab_preview  # noqa: E402
from sim_bridge.operators import make_operator  # noqa: E402


def _held_frame(lab: Lab, task: str, seed: int, pad: str = "train", slip_x: float | None = None,
                until: str = "transfer") -> np.ndarray:
    """The tactile map once the scripted operator reaches phase ``until`` with the object held."""
    lab.reset(task, seed, pad=pad)
    if slip_x is not None:
        lab.task.slip = np.array([slip_x, 0.0, -0.0015])
    operator = make_operator(task, seed)
    obs = None
    while operator.phase != until:
        obs, _ = lab.step(operator.act(lab.privileged_state()))
    return obs["tactile"]


def _strongest_shear_on_the_hub(lab: Lab, seed: int) -> np.ndarray:
    """The frame with the largest marker displacement while a plug 3 mm off is pushed onto the hub
    (by the operator that does not know of the slip)."""
    lab.reset("usb_plug", seed)
    lab.task.slip = np.array([0.003, 0.0, -0.0015])
    operator = make_operator("usb_plug", seed, blind=True)
    best, best_shear = None, -1.0
    info = {"done": False}
    while not info["done"]:
        obs, info = lab.step(operator.act(lab.privileged_state()))
        shear = float(np.abs(lab.gelsight.markers).max())
        if operator.phase == "insert" and shear > best_shear:
            best, best_shear = obs["tactile"], shear
    return best


def gelsight_figure(out: Path, seed: int = 3) -> Path:
    """LAB previews: plug grasps at three in-hand offsets, a block grasp, a slip under load, and the
    train vs test pad on one contact (the paper's GelSight figure, in simulation)."""
    with Lab(LabConfig(render=False)) as lab:
        panels = [
            ("plug, offset -2.5 mm", _held_frame(lab, "usb_plug", seed, slip_x=-0.0025)),
            ("plug, offset 0 mm", _held_frame(lab, "usb_plug", seed, slip_x=0.0)),
            ("plug, offset +2.5 mm", _held_frame(lab, "usb_plug", seed, slip_x=0.0025)),
            ("rectangle block grasp", _held_frame(lab, "rect_stack", seed)),
            ("plug jammed on the hub face (shear)", _strongest_shear_on_the_hub(lab, seed)),
            ("cube grasp", _held_frame(lab, "cube_stack", seed)),
            ("plug, train pad", _held_frame(lab, "usb_plug", seed, pad="train", slip_x=0.001)),
            ("same contact, test pad", _held_frame(lab, "usb_plug", seed, pad="test", slip_x=0.001)),
        ]
    fig, axes = plt.subplots(3, 4, figsize=(13, 8.6), gridspec_kw={"height_ratios": [1, 1, 1]})
    for i, (ax, (title, tactile)) in enumerate(zip(axes[:2].ravel(), panels)):
        ax.imshow(lab_preview(tactile))
        ax.set_title(f"{title}\ndepth max {tactile[..., 0].max():.1f} px, "
                     f"|strain| max {np.abs(tactile[..., 1:]).max():.1f} px", fontsize=8)
        ax.set_xticks([]), ax.set_yticks([])
    # the depth channel alone, where the plug's ridges and the pads' differences show
    for ax, index in zip(axes[2], (0, 2, 3, 7)):
        title, tactile = panels[index]
        shown = ax.imshow(tactile[..., 0], cmap="magma", vmin=0, vmax=8)
        ax.set_title(f"depth (px): {title}", fontsize=8)
        ax.set_xticks([]), ax.set_yticks([])
    fig.colorbar(shown, ax=axes[2].tolist(), shrink=0.8, label="depth (px)")
    fig.suptitle(f"Simulated GelSight Mini, LAB preview (L: depth, a: strain x, b: strain y); "
                 f"240 x 320 px at {MM_PER_PIXEL} mm, image x toward the fingertip", fontsize=10)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return out
