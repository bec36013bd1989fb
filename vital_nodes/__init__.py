"""vital_nodes: rclpy nodes, thin adapters over sim_bridge and vital. The only package that imports rclpy."""

import os
import signal
import sys
import threading
from pathlib import Path

#: set by SIGINT / SIGTERM to a node process; `vital_nodes.ros.run` stops on it
STOP = threading.Event()


def request_stop(*_) -> None:
    STOP.set()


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
