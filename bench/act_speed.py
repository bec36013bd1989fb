"""ACT training-step and inference timing, this checkout's code against a saved copy of older code, in one run.

    OMP_NUM_THREADS=2 .venv/bin/python bench/act_speed.py --old /tmp/act_orig --profile cpu --json
    OMP_NUM_THREADS=2 .venv/bin/python bench/act_speed.py --old /tmp/act_orig --profile authors --steps 5

``--old DIR`` holds copies of an older ``modeling_act.py`` and ``encoders.py`` (e.g. ``git show
REV:vital/models/policies/act/modeling_act.py``); they are loaded as separate modules beside the installed
``vital`` so that both run in the same process with the same torch and the same weights. Steps
alternate old, new, old, new (ABAB) and the medians are printed. Without ``--old`` only this checkout's
code is timed.

Profiles: ``cpu`` (vital.models.policies.act PROFILES["cpu"]: 48 x 64, hidden 256, batch 8) and ``authors``
(the VITaL authors' configuration at 96 x 128: hidden 512, ff 3200, 4 / 7 layers, chunk 20, batch 4, six
cameras + GelSight, frozen tactile encoder, as ../shared/peer/sxs_act.py). Random inputs; one training
step is forward, backward and a fused AdamW step; inference is ``for_inference()`` then ``predict_chunk``
on a batch of one.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import statistics
import sys
import time
import types
from pathlib import Path

import torch


def load_old(folder: Path) -> types.ModuleType:
    """The older modeling_act.py + encoders.py in ``folder`` as a module (``.ACTPolicy``)."""
    enc_spec = importlib.util.spec_from_file_location("_old_act_encoders", folder / "encoders.py")
    encoders = importlib.util.module_from_spec(enc_spec)
    sys.modules[enc_spec.name] = encoders
    enc_spec.loader.exec_module(encoders)
    source = (folder / "modeling_act.py").read_text()
    for old, new in [("from ...encoders import", "from _old_act_encoders import"),
                     ("from ...features import", "from vital.data.features import"),
                     ("from ..base import", "from vital.models.policies.base import"),
                     ("from ..chunking import", "from vital.models.policies.chunking import"),
                     ("from .configuration_act import", "from vital.models.policies.act.configuration_act import")]:
        source = source.replace(old, new)
    module = types.ModuleType("_old_act_modeling")
    module.__file__ = str(folder / "modeling_act.py")
    sys.modules[module.__name__] = module
    exec(compile(source, module.__file__, "exec"), module.__dict__)
    return module


def setup(profile: str):
    from vital.models.policies.act.configuration_act import PROFILES, ACTConfig

    if profile == "cpu":
        cfg = dataclasses.replace(PROFILES["cpu"], modality="visuotactile")
    else:
        cfg = ACTConfig(modality="visuotactile", image_size=(96, 128), tactile_size=(96, 128), horizon=20,
                        batch_size=4, threads=2)
    z3, o3, z4, o4 = [0.0] * 3, [1.0] * 3, [0.0] * 4, [1.0] * 4
    stats = {"image": {"mean": z3, "std": o3}, "tactile": {"mean": z3, "std": o3}, "state": {"mean": z4, "std": o4},
             "goal": {"mean": z4, "std": o4, "min": z4, "max": o4}, "relative": {"mean": z4, "std": o4}}
    return cfg, stats


def batch(cfg, b: int, generator: torch.Generator) -> dict:
    (h, w), (th, tw), n = cfg.image_size, cfg.tactile_size, len(cfg.cameras)
    r = lambda *shape: torch.rand(*shape, generator=generator)  # noqa: E731
    return {"state": r(b, 4), "images": r(b, n, 3, h, w), "tactile": r(b, 3, th, tw), "action": r(b, cfg.horizon, 4),
            "action_is_pad": torch.zeros(b, cfg.horizon, dtype=torch.bool)}


class Runner:
    def __init__(self, cls, cfg, stats, state_dict=None) -> None:
        torch.manual_seed(0)
        self.policy = cls(cfg, stats)
        if state_dict is not None:
            self.policy.load_state_dict(state_dict)
        self.policy.tactile_encoder.requires_grad_(False)  # frozen, as the authors train
        self.opt = torch.optim.AdamW(self.policy.optim_groups(), weight_decay=1e-4, fused=True)
        self.inf = cls(cfg, stats)
        self.inf.load_state_dict(self.policy.state_dict())
        self.inf.for_inference()
        self.cfg = cfg

    def train_step(self, data: dict) -> None:
        self.policy.train()
        loss, _ = self.policy(data)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()

    def infer(self, data: dict) -> None:
        self.inf.predict_chunk(data)


CLOCK = time.perf_counter


def timed(fn, arg) -> float:
    t = CLOCK()
    fn(arg)
    return CLOCK() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", choices=("cpu", "authors"), default="cpu")
    ap.add_argument("--old", type=Path, help="folder with an older modeling_act.py and encoders.py")
    ap.add_argument("--steps", type=int, default=10, help="timed training steps per implementation")
    ap.add_argument("--infer", type=int, default=15, help="timed inferences per implementation")
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--cpu-time", action="store_true",
                    help="time the main thread's CPU time instead of wall time: with --threads 1, a comparison that a "
                         "loaded machine disturbs less (not a latency)")
    ap.add_argument("--json", action="store_true", help="(kept for symmetry with vital bench: always JSON)")
    args = ap.parse_args()
    if args.cpu_time:
        global CLOCK
        CLOCK = time.thread_time
    torch.set_num_threads(args.threads)
    from vital.models.policies.act.modeling_act import ACTPolicy

    cfg, stats = setup(args.profile)
    runners = {"new": Runner(ACTPolicy, cfg, stats)}
    if args.old is not None:
        runners["old"] = Runner(load_old(args.old).ACTPolicy, cfg, stats, runners["new"].policy.state_dict())
    gen = torch.Generator().manual_seed(0)
    train_data = [batch(cfg, cfg.batch_size, gen) for _ in range(4)]
    infer_data = [batch(cfg, 1, gen) for _ in range(4)]
    order = sorted(runners, reverse=True)  # old first: old, new, old, new, ...
    for name in order:
        for i in range(args.warmup):
            if args.steps:
                runners[name].train_step(train_data[i % 4])
            runners[name].infer(infer_data[i % 4])
    times = {name: {"train": [], "infer": []} for name in runners}
    for i in range(args.steps):
        for name in order:
            times[name]["train"].append(timed(runners[name].train_step, train_data[i % 4]))
    for i in range(args.infer):
        for name in order:
            times[name]["infer"].append(timed(runners[name].infer, infer_data[i % 4]))
    out = {"profile": args.profile, "image_size": list(cfg.image_size), "batch": cfg.batch_size,
           "hidden": cfg.hidden_dim, "threads": torch.get_num_threads(), "torch": torch.__version__,
           "clock": "thread cpu time" if args.cpu_time else "wall"}
    for name, t in times.items():
        out[name] = {}
        if t["train"]:
            out[name].update(train_ms_median=round(statistics.median(t["train"]) * 1e3, 1),
                             train_ms=[round(x * 1e3) for x in t["train"]],
                             samples_per_s=round(cfg.batch_size / statistics.median(t["train"]), 2))
        if t["infer"]:
            out[name].update(infer_ms_median=round(statistics.median(t["infer"]) * 1e3, 2),
                             infer_ms_min=round(min(t["infer"]) * 1e3, 2))
    if "old" in out:
        for key in ("train", "infer"):
            if times["new"][key]:
                out[f"{key}_speedup"] = round(out["old"][f"{key}_ms_median"] / out["new"][f"{key}_ms_median"], 3)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
