"""What the command groups share: argument types and options, printing."""

from __future__ import annotations

import argparse
import json
import math
import os


def print_json(obj: dict) -> None:
    print(json.dumps(obj, indent=2))


def first_process() -> bool:
    """False in a torchrun job's other processes, so that a result is printed once."""
    return os.environ.get("RANK", "0") == "0"


def add_device(parser, loader: bool = False) -> None:
    parser.add_argument("--device", default="auto", metavar="auto|cpu|cuda|cuda:N",
                        help="where to run (default auto: CUDA when available, else the CPU)")
    if loader:
        parser.add_argument("--loader-workers", type=int, metavar="N",
                            help="DataLoader worker processes (default: 0 on the CPU, up to 8 on CUDA)")


def task_names() -> list[str]:
    from sim_bridge.tasks import TASKS

    return list(TASKS)


def point(text: str) -> tuple[float, float, float]:
    """argparse type: x,y,z in metres."""
    try:
        point = tuple(float(v) for v in text.split(","))
    except ValueError:
        point = ()
    if len(point) != 3 or not all(map(math.isfinite, point)):
        raise argparse.ArgumentTypeError(f"expected x,y,z in metres, got {text!r}")
    return point


def camera_list(text: str) -> tuple[str, ...]:
    from ..data.features import CAMERA_NAMES

    names = () if text.strip().lower() == "none" else tuple(n.strip() for n in text.split(",") if n.strip())
    unknown = [n for n in names if n not in CAMERA_NAMES]
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown cameras {unknown}; valid: {', '.join(CAMERA_NAMES)} or 'none'")
    return names


def task_name(name: str) -> str:
    """argparse type: a task name, or an error listing the valid ones."""
    from sim_bridge.tasks import TASKS

    if name not in TASKS:
        raise argparse.ArgumentTypeError(f"unknown task {name!r}; valid tasks: {', '.join(TASKS)}")
    return name
