"""Benchmarks of a training step: pretraining and policy training, split into stages."""

from __future__ import annotations

import os
import time

import numpy as np

from ..data.dataset import Preprocessing, load_episodes, normalisation_stats
from ..models.normalisation import Normaliser
from ..models.pretraining.configuration_pretraining import make_config as pretrain_config
from ..models.pretraining.modeling_pretraining import build_model
from ..training.device import grad_scaler, resolve_device, to_device
from ..training.loader import step_loader
from ..training.pretrain import gather, pretrain_step, step_batch, step_picks
from ..training.train import make_config, setup, train_batch, train_step
from .devices import device_facts, synchronize


def bench_pretrain(bags, profile: str, steps: int = 10, overrides: list[str] | None = None, cache_dir=None,
                   device: str = "auto") -> dict:
    """Pretraining throughput (images/s through both encoders, forward + backward + step), peak
    resident memory, and how fast the cached dataset serves samples (one timestep of all cameras
    + tactile + position = one sample). On ``device`` (auto|cpu|cuda|cuda:N): the step is the
    pretraining loop's (autocast, fp32 loss, scaled backward), batches copied to the device before
    the clock starts and the GPU synchronised around each timed step; ``peak_gpu_memory_mb`` on CUDA."""
    import resource

    import torch

    device = resolve_device(device)
    config = pretrain_config(profile, overrides)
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
        synchronize(device)
        begin = time.perf_counter()
        pretrain_step(model, optimiser, scaler, batch, config, device)  # on the CPU: no autocast, no scaling
        synchronize(device)
        timings.append(time.perf_counter() - begin)
    per_step = float(np.mean(timings[1:]))  # the first step warms up
    images = config.episodes_per_step * config.n_samples * (len(config.cameras) + 1)
    return {
        "profile": profile, "image_size": list(config.image_size), "tactile_size": list(config.tactile_size),
        "cameras": len(config.cameras), "images_per_step": images, "threads": torch.get_num_threads(),
        "seconds_per_step": per_step, "images_per_second": images / per_step,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "loader_samples_per_second": loader_rate, **device_facts(device),
    }


def bench_train(bags, policy_name: str, profile: str, modality: str = "visuotactile", steps: int = 5,
                encoders: str | None = None, overrides: list[str] | None = None, cache_dir=None,
                device: str = "auto") -> dict:
    """Where a training step's time goes, and the process's peak memory.

    Stages (ms per step, mean over ``steps`` after one warm-up step): data (sampling + batch
    tensors, and on a GPU the copy to it), encoders_forward / encoders_backward (every ResNet-18,
    timed by module hooks), head_forward / head_backward (the rest: ACT's transformer and CVAE, DP's
    UNet; losses and normalisation), optimiser (gradient clipping + AdamW step). The step is
    `vital.training.train.train_step` (autocast and loss scaling on CUDA) on ``device`` (auto|cpu|cuda|cuda:N).

    On CUDA every stage boundary, hooks included, synchronises the GPU so that the split is honest;
    those waits slow the step, so ``loop_samples_per_second`` also gives the training loop's own
    rate over as many steps (`vital.training.loader` batches, no hooks, synchronised only at the ends).
    On the CPU nothing synchronises, the hooks cost nothing measurable, and that figure is None."""
    import resource

    import torch

    device = resolve_device(device)
    config = make_config(policy_name, profile, modality, encoders, overrides)
    if config.threads:
        torch.set_num_threads(config.threads)
    policy, optimiser, episodes, _ = setup(policy_name, bags, config, cache_dir, device)
    scaler = grad_scaler(device)
    policy.train()

    def sync() -> None:
        synchronize(device)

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
            "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", "default"), **device_facts(device)}


def _union_length(spans: list[list[float]]) -> float:
    """Total length covered by [start, end] intervals."""
    total, reach = 0.0, -np.inf
    for start, end in sorted(spans):
        if end > max(start, reach):
            total += end - max(start, reach)
            reach = end
    return total
