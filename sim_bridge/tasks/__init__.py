"""The lab's tasks, by name."""

from .base import MAX_STEPS, Outcome, Task
from .stacking import CubeStack, RectStack
from .usb_plug import UsbPlug

TASKS: dict[str, type[Task]] = {cls.name: cls for cls in (UsbPlug, RectStack, CubeStack)}


def make_task(name: str) -> Task:
    """A fresh task object; an unknown name raises ValueError listing the valid ones."""
    try:
        return TASKS[name]()
    except KeyError:
        raise ValueError(f"unknown task {name!r}; valid tasks: {', '.join(TASKS)}") from None


__all__ = ["MAX_STEPS", "Outcome", "TASKS", "Task", "make_task"]
