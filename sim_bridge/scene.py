"""Builds a task's MuJoCo model: the lab bench (assets/scene.xml, with the Panda) plus the task's props."""

from __future__ import annotations

from pathlib import Path

import mujoco

ASSETS = Path(__file__).parent / "assets"


def build_model(props_xml: str, model_name: str) -> mujoco.MjModel:
    """Compile the bench with ``props_xml`` (MJCF elements: <asset>, <worldbody>, ...) added to it."""
    xml = f'<mujoco model="{model_name}">\n  <include file="scene.xml"/>\n{props_xml}\n</mujoco>\n'
    assets = {p.name: p.read_bytes() for p in ASSETS.glob("*.xml")}
    return mujoco.MjModel.from_xml_string(xml, assets=assets)


def box(name: str | None, pos, half_size, rgba=None, cls: str = "prop", **attrs) -> str:
    """One MJCF box geom, so that props built from many boxes stay readable."""
    fields = {"type": "box", "class": cls, "pos": _vec(pos), "size": _vec(half_size)}
    if name:
        fields["name"] = name
    if rgba is not None:
        fields["rgba"] = _vec(rgba)
    fields.update({k: (_vec(v) if isinstance(v, (tuple, list)) else str(v)) for k, v in attrs.items()})
    return "<geom " + " ".join(f'{k}="{v}"' for k, v in fields.items()) + "/>"


def _vec(values) -> str:
    return " ".join(f"{float(v):.6g}" for v in values)
