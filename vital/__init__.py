"""vital: data, learning and evaluation for VITaL Lab. No ROS imports here.

Torch's OpenMP threads spin-wait between parallel regions by default. On a 2-core machine shared
with the simulator, the sensor nodes or evaluation workers, a spinning thread keeps the other
process off its core and every call becomes several times slower (a ResNet-18 over six 48 x 64
images next to one busy process, timed by a throw-away script: p50 25-290 ms spinning, 13 ms
passive; docs/benchmarks.md).
Waiting passively is set here, before anything imports torch, unless the environment says otherwise.
"""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
