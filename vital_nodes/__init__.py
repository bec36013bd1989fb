"""vital_nodes: rclpy nodes, thin adapters over sim_bridge and vital. The only package that imports rclpy."""

import signal
import sys
import threading

#: set by SIGINT / SIGTERM to a node process; `vital_nodes.ros.run` stops on it
STOP = threading.Event()


def request_stop(*_) -> None:
    STOP.set()


# A node run as `python -m vital_nodes.<node>` (vital bringup, the tests) that is told to stop while
# it still imports (a second or more on a loaded machine) would raise KeyboardInterrupt from deep in
# an import, with a traceback, or, caught by the wrong handler, never stop: the request is kept
# instead, from the first line run, and the node exits 0 as soon as it starts. While the package
# is imported under -m, sys.argv[0] is "-m" (the `vital` command and library use keep Python's handlers).
if sys.argv[:1] == ["-m"]:
    for _signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(_signum, request_stop)

import vital  # noqa: E402,F401  (sets torch's thread wait policy before a node imports torch)
