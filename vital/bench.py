"""Benchmarks of the simulated lab. They print figures; nothing here asserts on time."""

from __future__ import annotations

import itertools
import os
import time

import cv2
import numpy as np
from tqdm import tqdm

from sim_bridge import Lab, LabConfig
from sim_bridge.cameras import CAMERA_NAMES
from sim_bridge.operators import run_episode


def bench_sim(task: str, height: int = 240, width: int = 320, seed: int = 0, repeats: int = 2) -> dict:
    """Real-time factors of one scripted episode replayed with and without the six cameras.

    physics_rtf: simulated seconds per wall-clock second of physics + impedance control alone.
    cameras_rtf: the same with all six cameras rendered at every 10 Hz step.
    sensors_rtf: the same with the six cameras and the GelSight at every 10 Hz step.
    Each figure is the best of ``repeats`` replays of the same goals.
    """
    lab = Lab(LabConfig(height=height, width=width, render=False, tactile=False))
    goals: list[np.ndarray] = []
    run_episode(lab, task, seed, on_step=lambda obs, goal, info: goals.append(goal))
    sim_seconds = len(goals) / lab.config.control_hz

    def replay(render: bool, tactile: bool) -> float:
        lab.config.render, lab.config.tactile = render, tactile
        best = np.inf
        for _ in range(repeats):
            lab.reset(task, seed)
            start = time.perf_counter()
            for goal in goals:
                lab.step(goal)
            best = min(best, time.perf_counter() - start)
        return best

    physics = replay(render=False, tactile=False)
    cameras = replay(render=True, tactile=False)
    sensors = replay(render=True, tactile=True)
    frames = 60  # camera frames alone, on the final state
    start = time.perf_counter()
    for i in range(frames):
        lab.cameras.render(lab.data, CAMERA_NAMES[i % len(CAMERA_NAMES)])
    ms_per_frame = 1000 * (time.perf_counter() - start) / frames
    controller_us, physics_us = _tick_split(lab, task, seed, goals[:100])
    lab.close()
    return {
        "task": task, "height": height, "width": width, "steps": len(goals), "cameras": len(CAMERA_NAMES),
        "us_per_tick_controller": controller_us, "us_per_tick_physics": physics_us,
        "sim_seconds": sim_seconds,
        "physics_rtf": sim_seconds / physics,
        "cameras_rtf": sim_seconds / cameras,
        "sensors_rtf": sim_seconds / sensors,
        "ms_per_step_physics": 1000 * physics / len(goals),
        "ms_per_step_sensors": 1000 * sensors / len(goals),
        "ms_per_camera_frame": ms_per_frame,
    }


def _tick_split(lab: Lab, task: str, seed: int, goals, calls: int = 5000) -> tuple[float, float]:
    """Microseconds per 1 kHz tick in the impedance controller (torques computed and applied) and
    in MuJoCo's ``mj_step1`` + ``mj_step2``, from the state after replaying ``goals`` (mid-task,
    the plug in the fingers for usb_plug), holding the last goal."""
    import mujoco

    lab.config.render = lab.config.tactile = False
    lab.reset(task, seed)
    for goal in goals:
        lab.step(goal)
    controller, start = 0.0, time.perf_counter()
    for _ in range(calls):  # Lab._tick, with the controller's share timed inside it
        mujoco.mj_step1(lab.model, lab.data)
        before = time.perf_counter()
        lab.controller.apply()
        controller += time.perf_counter() - before
        mujoco.mj_step2(lab.model, lab.data)
    physics = time.perf_counter() - start - controller
    return 1e6 * controller / calls, 1e6 * physics / calls


def bench_workspace(low=None, high=None, task: str = "cube_stack", settle_steps: int = 40,
                    hold_steps: int = 20, bags=None) -> dict:
    """How steadily the arm holds a goal at each corner of a workspace box (default: the lab's).

    Each corner is approached from the task's home pose for ``settle_steps`` 10 Hz steps, then held
    for ``hold_steps``; ``max_error_mm`` is the hand's largest distance from the corner while held,
    ``peak_to_peak_mm`` the largest swing along one axis (an oscillation, rather than an offset).
    With ``bags`` (a folder of episode bags) it adds the box the demonstrations' goals span.
    """
    box = {"workspace_low": tuple(low)} if low is not None else {}
    box |= {"workspace_high": tuple(high)} if high is not None else {}
    config = LabConfig(render=False, tactile=False, **box)
    corners = []
    with Lab(config) as lab:
        for corner in itertools.product(*zip(config.workspace_low, config.workspace_high)):
            lab.reset(task, seed=0)
            goal = [*corner, 0.04]
            for _ in range(settle_steps):
                lab.step(goal)
            held = np.array([lab.step(goal)[0]["ee_pos"] for _ in range(hold_steps)])
            corners.append({
                "corner": [round(c, 3) for c in corner],
                "max_error_mm": 1000 * float(np.linalg.norm(held - corner, axis=1).max()),
                "peak_to_peak_mm": 1000 * float(np.ptp(held, axis=0).max()),
            })
    result = {
        "task": task, "low": list(config.workspace_low), "high": list(config.workspace_high),
        "settle_steps": settle_steps, "hold_steps": hold_steps, "corners": corners,
        "worst_error_mm": max(c["max_error_mm"] for c in corners),
    }
    if bags is not None:
        result["demo_goals"] = demo_goal_extent(bags)
    return result


def demo_goal_extent(root) -> dict:
    """The box spanned by the goal positions sent in every finished episode bag under ``root``."""
    from . import bags, messages, topics

    episodes = bags.scan(root)["finished"]
    if not episodes:
        raise ValueError(f"{root}: no finished episode bags")
    goals = np.array([messages.pose_position(message) for path in tqdm(episodes, desc="demo goals", unit="bag")
                      for _, _, message in bags.read_messages(path, {topics.GOAL_POSE})])
    return {"episodes": len(episodes), "goals": len(goals),
            "low": [round(float(v), 4) for v in goals.min(axis=0)],
            "high": [round(float(v), 4) for v in goals.max(axis=0)]}


def bench_operators(tasks: list[str], episodes: int, first_seed: int = 0, goal_noise: float = 0.0,
                    blind: bool = False) -> dict:
    """Scripted success rate and episode length per task over seeds first_seed .. first_seed + episodes,
    optionally with Gaussian goal noise (m) and, for usb_plug, the blind (no-feedback) operator."""
    results = {}
    with Lab(LabConfig(render=False, tactile=False)) as lab:
        for task in tasks:
            runs = [run_episode(lab, task, seed, goal_noise=goal_noise, blind=blind)
                    for seed in tqdm(range(first_seed, first_seed + episodes), desc=task, leave=False)]
            lengths = np.array([r["steps"] for r in runs])
            failures = [{"seed": r["seed"], "reason": r["reason"]} for r in runs if not r["success"]]
            results[task] = {
                "episodes": episodes, "goal_noise": goal_noise, "blind": blind,
                "success_rate": float(np.mean([r["success"] for r in runs])),
                "mean_length": float(lengths.mean()),
                "min_length": int(lengths.min()),
                "max_length": int(lengths.max()),
                "failures": failures,
            }
    return results


def bench_gelsight(task: str = "usb_plug", seed: int = 0, pad: str = "train", one_core: bool = True) -> dict:
    """Milliseconds per simulated GelSight frame over the states of one scripted episode.

    The episode is simulated first; its states are then replayed into a mirror lab and only the
    sensor update is timed. With ``one_core`` the process (OpenCV and Mesa's threads included) is
    pinned to one CPU.
    """
    if one_core:
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
        cv2.setNumThreads(1)
    with Lab(LabConfig(render=False, tactile=False)) as sim, Lab(LabConfig(render=False, tactile=False)) as mirror:
        states: list[np.ndarray] = []
        run_episode(sim, task, seed, on_step=lambda obs, goal, info: states.append(sim.physics_state()))
        mirror.reset(task, seed, pad=pad)
        sensor = mirror.gelsight
        sensor.update(mirror.data)  # creates the renderer outside the timing
        times, in_contact = [], []
        for state in states:
            mirror.load_state(state)  # (tactile is off in the mirror, so only the timed call senses)
            start = time.perf_counter()
            sensor.update(mirror.data)
            times.append(1000 * (time.perf_counter() - start))
            in_contact.append(sensor.normal_force > 0)
    times, in_contact = np.array(times), np.array(in_contact)
    return {
        "task": task, "pad": pad, "frames": len(times), "frames_in_contact": int(in_contact.sum()),
        "one_core": one_core,
        "ms_per_frame": float(times.mean()),
        "p95_ms": float(np.percentile(times, 95)),
        "ms_per_frame_in_contact": float(times[in_contact].mean()) if in_contact.any() else None,
        "ms_per_frame_no_contact": float(times[~in_contact].mean()) if (~in_contact).any() else None,
    }


def _sync(device) -> None:
    """Wait for the GPU's queued work, so that a clock reading covers it; nothing on the CPU (the same
    code path there as before devices)."""
    if device.type == "cuda":
        import torch

        torch.cuda.synchronize(device)


def _device_facts(device) -> dict:
    """Where a benchmark ran: the device, the GPU's name, peak GPU memory (MiB; None on the CPU)."""
    import torch

    from .device import peak_memory_mb

    return {"device": str(device), "gpu": torch.cuda.get_device_name(device) if device.type == "cuda" else None,
            "peak_gpu_memory_mb": peak_memory_mb(device)}


def bench_pretrain(bags, profile: str, steps: int = 10, overrides: list[str] | None = None, cache_dir=None,
                   device: str = "auto") -> dict:
    """Pretraining throughput (images/s through both encoders, forward + backward + step), peak
    resident memory, and how fast the cached dataset serves samples (one timestep of all cameras
    + tactile + position = one sample). On ``device`` (auto|cpu|cuda|cuda:N): the step is the
    pretraining loop's (autocast, fp32 loss, scaled backward), batches copied to the device before
    the clock starts and the GPU synchronised around each timed step; ``peak_gpu_memory_mb`` on CUDA."""
    import resource

    import torch

    from .dataset import Preprocessing, load_episodes, normalisation_stats
    from .device import grad_scaler, resolve_device, to_device
    from .pretrain import Normaliser, build_model, gather, make_config, pretrain_step, step_batch, step_picks

    device = resolve_device(device)
    config = make_config(profile, overrides)
    if config.threads:
        torch.set_num_threads(config.threads)
    min_length = (config.n_samples - 1) * config.dt_min + 1
    episodes = load_episodes(bags, Preprocessing.of(config), cache_dir, min_length=min_length)
    norm = Normaliser(normalisation_stats(episodes))

    start, samples = time.perf_counter(), 0
    while time.perf_counter() - start < 3.0:
        picks = step_picks(config, episodes, samples)
        gather(episodes, picks, norm)
        samples += sum(len(steps) for _, steps in picks)
    loader_rate = samples / (time.perf_counter() - start)

    model = build_model(config).to(device)
    optimiser = torch.optim.Adam(model.parameters(), lr=config.lr_encoder)
    scaler = grad_scaler(device)
    timings = []
    for step in range(steps + 1):
        batch = to_device(step_batch(config, episodes, norm, step), device)
        _sync(device)
        begin = time.perf_counter()
        pretrain_step(model, optimiser, scaler, batch, config, device)  # on the CPU: no autocast, no scaling
        _sync(device)
        timings.append(time.perf_counter() - begin)
    per_step = float(np.mean(timings[1:]))  # the first step warms up
    images = config.episodes_per_step * config.n_samples * (len(config.cameras) + 1)
    return {
        "profile": profile, "image_size": list(config.image_size), "tactile_size": list(config.tactile_size),
        "cameras": len(config.cameras), "images_per_step": images, "threads": torch.get_num_threads(),
        "seconds_per_step": per_step, "images_per_second": images / per_step,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "loader_samples_per_second": loader_rate, **_device_facts(device),
    }


def bench_train(bags, policy_name: str, profile: str, modality: str = "visuotactile", steps: int = 5,
                encoders: str | None = None, overrides: list[str] | None = None, cache_dir=None,
                device: str = "auto") -> dict:
    """Where a training step's time goes, and the process's peak memory.

    Stages (ms per step, mean over ``steps`` after one warm-up step): data (sampling + batch
    tensors, and on a GPU the copy to it), encoders_forward / encoders_backward (every ResNet-18,
    timed by module hooks), head_forward / head_backward (the rest: ACT's transformer and CVAE, DP's
    UNet; losses and normalisation), optimiser (gradient clipping + AdamW step). The step is
    `vital.train.train_step` (autocast and loss scaling on CUDA) on ``device`` (auto|cpu|cuda|cuda:N).

    On CUDA every stage boundary, hooks included, synchronises the GPU so that the split is honest;
    those waits slow the step, so ``loop_samples_per_second`` also gives the training loop's own
    rate over as many steps (`vital.loader` batches, no hooks, synchronised only at the ends).
    On the CPU nothing synchronises, the hooks cost nothing measurable, and that figure is None."""
    import resource

    import torch

    from .device import grad_scaler, resolve_device, to_device
    from .loader import step_loader
    from .train import make_config, setup, train_batch, train_step

    device = resolve_device(device)
    config = make_config(policy_name, profile, modality, encoders, overrides)
    if config.threads:
        torch.set_num_threads(config.threads)
    policy, optimiser, episodes, _ = setup(policy_name, bags, config, cache_dir, device)
    scaler = grad_scaler(device)
    policy.train()

    def sync() -> None:
        _sync(device)

    # Encoder forward: module hooks. Encoder backward: from the gradient reaching an encoder's
    # output to the last gradient accumulated into its parameters (intervals merged, as DP's
    # per-camera encoders may interleave).
    forward_time, backward_spans, started, hooks = [0.0], [], {}, []

    def instrument(encoder) -> None:
        span: list[float] = []  # this encoder's backward interval in the current step

        def before(module, inputs):
            sync()
            started[module] = time.perf_counter()

        def after(module, inputs, output):
            sync()
            forward_time[0] += time.perf_counter() - started[module]
            if output.requires_grad:
                span[:] = [0.0, 0.0]
                backward_spans.append(span)
                output.register_hook(lambda grad: mark(0))

        def mark(end: int) -> None:
            sync()
            span[end] = time.perf_counter()

        hooks.append(encoder.register_forward_pre_hook(before))
        hooks.append(encoder.register_forward_hook(after))
        for p in (p for p in encoder.parameters() if p.requires_grad):
            hooks.append(p.register_post_accumulate_grad_hook(lambda p: mark(1)))

    for encoder in [*policy.vision_encoders(), getattr(policy, "tactile_encoder", None)]:
        if encoder is not None:
            instrument(encoder)

    marks: dict[str, float] = {}

    def forward(batch):  # the model train_step calls: the policy, with the end of the forward pass marked
        out = policy(batch)
        sync()
        marks["forward"] = time.perf_counter()
        return out

    class MarkingScaler:
        """train_step's loss scaler, marking the end of the backward pass (train_step unscales
        right after it)."""

        def scale(self, loss):
            return scaler.scale(loss)

        def unscale_(self, optimiser):
            sync()
            marks["backward"] = time.perf_counter()
            scaler.unscale_(optimiser)

        def step(self, optimiser):
            scaler.step(optimiser)

        def update(self):
            scaler.update()

    stages = {k: [] for k in ("data", "encoders_forward", "head_forward", "encoders_backward", "head_backward",
                              "optimiser")}
    for step in range(steps + 1):
        forward_time[0] = 0.0
        backward_spans.clear()
        sync()
        t0 = time.perf_counter()
        batch = to_device(train_batch(episodes, config, step), device)
        sync()
        t1 = time.perf_counter()
        train_step(forward, policy, optimiser, MarkingScaler(), batch, device)
        sync()
        t4 = time.perf_counter()
        t2, t3 = marks["forward"], marks["backward"]
        forward_encoders, backward_encoders = forward_time[0], _union_length(backward_spans)
        if step == 0:
            continue  # warm-up
        for key, value in (("data", t1 - t0), ("encoders_forward", forward_encoders),
                           ("head_forward", t2 - t1 - forward_encoders), ("encoders_backward", backward_encoders),
                           ("head_backward", t3 - t2 - backward_encoders), ("optimiser", t4 - t3)):
            stages[key].append(1000 * value)
    ms = {k: float(np.mean(v)) for k, v in stages.items()}
    total = sum(ms.values())

    loop_rate = None
    if device.type == "cuda" and steps:
        for hook in hooks:
            hook.remove()
        loop = range(steps + 1, 2 * steps + 2)  # fresh batches; the first step after the hooks warms up
        for step, batch in zip(loop, step_loader(lambda s: train_batch(episodes, config, s), loop, device)):
            if step == loop.start + 1:
                sync()
                begin = time.perf_counter()
            train_step(policy, policy, optimiser, scaler, batch, device)
        sync()
        loop_rate = config.batch_size * steps / (time.perf_counter() - begin)
    return {"policy": policy_name, "profile": profile, "modality": modality, "batch_size": config.batch_size,
            "image_size": list(config.image_size), "cameras": len(config.cameras),
            "threads": torch.get_num_threads(), "steps": steps, "ms_per_step": total,
            "samples_per_second": 1000 * config.batch_size / total, "stages_ms": ms,
            "stages_share": {k: v / total for k, v in ms.items()},
            "loop_samples_per_second": loop_rate,
            "parameters": sum(p.numel() for p in policy.parameters()),
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", "default"), **_device_facts(device)}


def _union_length(spans: list[list[float]]) -> float:
    """Total length covered by [start, end] intervals."""
    total, reach = 0.0, -np.inf
    for start, end in sorted(spans):
        if end > max(start, reach):
            total += end - max(start, reach)
            reach = end
    return total


def _lab_in_real_time(stop, task: str = "usb_plug") -> None:
    """The load of sim_node + camera_node + gelsight_node: scripted episodes with six cameras and
    the GelSight, one step per 100 ms, until ``stop`` is set."""
    from sim_bridge.operators import make_operator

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

    from .device import resolve_device
    from .train import load_policy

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
        _sync(device)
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
                    _sync(device)
                start = time.perf_counter()
                goal = policy.select_action(obs)
                if not plan_ahead:
                    _sync(device)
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
            "alone": alone, "beside_lab": beside, **_device_facts(device)}
