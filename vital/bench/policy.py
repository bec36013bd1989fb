"""Inference latency of a trained policy per control step, alone and beside the lab."""

from __future__ import annotations

import os
import time

import numpy as np

from sim_bridge import Lab, LabConfig
from sim_bridge.operators import make_operator

from ..training.device import resolve_device
from ..training.train import load_policy
from .devices import device_facts, synchronize


def _lab_in_real_time(stop, task: str = "usb_plug") -> None:
    """The load of sim_node + camera_node + gelsight_node: scripted episodes with six cameras and
    the GelSight, one step per 100 ms, until ``stop`` is set."""
    with Lab(LabConfig(height=240, width=320)) as lab:
        seed = 0
        while not stop.is_set():
            lab.reset(task, seed)
            operator, info, tick = make_operator(task, seed), {"done": False}, time.monotonic()
            while not info["done"] and not stop.is_set():
                _, info = lab.step(operator.act(lab.privileged_state()))
                tick += 0.1
                time.sleep(max(0.0, tick - time.monotonic()))
            seed += 1


def bench_policy(path, steps: int = 60, threads: int = 1, task: str = "usb_plug", plan_ahead: int = 0,
                 device: str = "auto") -> dict:
    """Inference latency of ``policy.select_action`` per 10 Hz control step on live lab
    observations: alone, and beside the lab running in real time in another process (the load
    policy_node shares the machine with: physics, six cameras, GelSight). The top-level p50_ms /
    p95_ms are the latter, the deployment case. With ``plan_ahead`` (ticks) chunks are planned
    ahead on a worker thread as policy_node does (`ChunkQueue`), the steps are paced at 10 Hz so
    that the worker has the time between them, and the plans' own durations and how many were
    late (a tick had to wait for one) are reported too. The policy runs on ``device``
    (auto|cpu|cuda|cuda:N); on CUDA the GPU is synchronised around each timed call (but not around a
    tick when planning ahead, where that would wait for the worker's plan outside the clock) and
    ``peak_gpu_memory_mb`` is reported."""
    import multiprocessing

    import torch

    device = resolve_device(device)
    torch.set_num_threads(threads)
    policy = load_policy(path, device=device)
    cfg = policy.config
    if plan_ahead:
        policy.plan_ahead(plan_ahead, background=True)
    plan_ms = []
    predict_chunk = policy.predict_chunk

    def timed_predict_chunk(batch):
        start = time.perf_counter()
        chunk = predict_chunk(batch)
        synchronize(device)
        plan_ms.append(1000 * (time.perf_counter() - start))
        return chunk

    policy.predict_chunk = timed_predict_chunk

    def measure() -> dict:
        times, tick = [], time.monotonic()
        late_before = policy.chunks.late_plans if plan_ahead else 0
        plan_ms.clear()
        with Lab(LabConfig(height=240, width=320, tactile=cfg.uses_tactile)) as lab:
            obs = lab.reset(task, 0)
            policy.reset()
            for _ in range(steps + 1):
                if not plan_ahead:
                    synchronize(device)
                start = time.perf_counter()
                goal = policy.select_action(obs)
                if not plan_ahead:
                    synchronize(device)
                times.append(1000 * (time.perf_counter() - start))
                obs, info = lab.step(goal)
                if info["done"]:
                    obs = lab.reset(task, info["step"])
                    policy.reset()
                if plan_ahead:
                    tick += 0.1
                    time.sleep(max(0.0, tick - time.monotonic()))
            policy.reset()
        times = np.array(times[1:])  # the first call builds lazily
        result = {"p50_ms": float(np.percentile(times, 50)), "p95_ms": float(np.percentile(times, 95)),
                  "max_ms": float(times.max())}
        if plan_ahead:
            result.update(plans=len(plan_ms), late_plans=policy.chunks.late_plans - late_before,
                          plan_p50_ms=float(np.percentile(plan_ms, 50)), plan_p95_ms=float(np.percentile(plan_ms, 95)))
        return result

    alone = measure()
    context = multiprocessing.get_context("spawn")
    stop = context.Event()
    load = context.Process(target=_lab_in_real_time, args=(stop, task), daemon=True)
    load.start()
    time.sleep(5.0)  # let the load process import and start rendering
    try:
        beside = measure()
    finally:
        stop.set()
        load.join(30)
    return {"policy": policy.name, "modality": cfg.modality, "threads": threads, "steps": steps,
            "plan_ahead": plan_ahead, "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", "default"), **beside,
            "alone": alone, "beside_lab": beside, **device_facts(device)}
