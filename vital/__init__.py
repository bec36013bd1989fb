"""vital: data, learning and evaluation for VITaL Lab. No ROS imports here.

Torch's OpenMP threads spin-wait between parallel regions by default. On a 2-core machine shared
with the simulator, the sensor nodes or evaluation workers, a spinning thread keeps the other
process off its core and every call becomes several times slower (`OMP_WAIT_POLICY=ACTIVE vital
bench policy CKPT` against the default measures it beside the lab; docs/benchmarks.md).
Waiting passively is set here, before anything imports torch, unless the environment says otherwise.
Training has the machine to itself, and there the short spins pay: see `train_alone`.

numpy's OpenBLAS runs one thread per process for the same reason, unless the environment says
otherwise: our numpy matrices are small (the GelSight's 240 x 320 strain map interpolated from its
markers, the controller's Jacobians), and OpenBLAS's worker threads, which spin after each call,
made the GelSight map over twice as slow beside a busy process (`vital bench gelsight --all-cores`
beside a busy loop: 11.1-11.8 against 4.6-4.8 ms a frame; docs/reliability.md, Soak). Torch's own matrix work is not affected. Like the wait policy, it must be set
before numpy is first imported.
"""

import os

_WAIT_POLICY_GIVEN = "OMP_WAIT_POLICY" in os.environ
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def train_alone() -> None:
    """OpenMP's default waits (spin briefly, then sleep) for this process, unless the environment chose
    a policy: a Diffusion Policy training step waiting passively took 1.6-1.8x as long
    (docs/benchmarks.md). For commands that train with the machine to themselves, before torch is
    imported. The processes they start that import vital (evaluation workers, nodes) wait passively."""
    if not _WAIT_POLICY_GIVEN:
        os.environ.pop("OMP_WAIT_POLICY", None)
