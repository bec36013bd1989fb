"""vital_nodes: rclpy nodes, thin adapters over sim_bridge and vital. The only package that imports rclpy."""

import os
import signal
import sys
from pathlib import Path


class StopFlag:
    """A stop request, set from a signal handler that cannot block or nest.

    Not a threading.Event: its ``set`` takes a lock, and a second signal arriving while the first
    handler holds it (Ctrl-C reaches a node both from the terminal and from `vital bringup`) ran a
    second handler inside the first, on the same thread, which then waited on that lock for ever.
    Nor any Python function: Python runs a pending signal's handler at the next bytecode boundary,
    also inside a handler, so a burst of signals nests one handler in another up to the recursion
    limit. The handler is therefore ``on_signal``, a dict's C ``__setitem__`` (signum -> frame),
    which runs no bytecode; the request is the dict being non-empty.
    """

    def __init__(self) -> None:
        self._requests: dict = {}
        self.on_signal = self._requests.__setitem__  # called as handler(signum, frame)

    def set(self) -> None:
        self._requests[0] = None

    def clear(self) -> None:
        self._requests.clear()

    def is_set(self) -> bool:
        return bool(self._requests)


#: set by SIGINT / SIGTERM to a node process; `vital_nodes.ros.run` stops on it
STOP = StopFlag()
#: the SIGINT / SIGTERM handler of a node process
request_stop = STOP.on_signal


#: the modules that are nodes (``python -m vital_nodes.<node>``)
NODE_MODULES = ("sim_node", "camera_node", "gelsight_node", "teleop_node", "recorder_node", "replay_node",
                "monitor_node", "policy_node")

# A node run as `python -m vital_nodes.<node>` (vital bringup, the tests) that is told to stop while
# it still imports (a second or more on a loaded machine) would raise KeyboardInterrupt from deep in
# an import, with a traceback: the request is kept instead, from this package's first line, and the
# node exits 0 as soon as it starts. Only for the node modules: `vital` (vital_nodes.cli) and library
# use keep Python's own handlers.
_argv = getattr(sys, "orig_argv", [])
if "-m" in _argv[:-1] and _argv[_argv.index("-m") + 1] in {f"vital_nodes.{name}" for name in NODE_MODULES}:
    for _signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(_signum, request_stop)

# Fast DDS reads its XML profiles when the first participant is made (rclpy.init), so this runs
# before any node, benchmark or test does: our writers' heartbeat (vital_nodes/fastdds_profile.xml).
# A profiles file the user names, or one in the working directory as Fast DDS looks for, is kept.
if "FASTRTPS_DEFAULT_PROFILES_FILE" not in os.environ and not Path("DEFAULT_FASTRTPS_PROFILES.xml").exists():
    os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(Path(__file__).with_name("fastdds_profile.xml"))

import vital  # noqa: E402,F401  (sets torch's thread wait policy before a node imports torch)
