"""`vital demo`: the lab and the whole pipeline, in minutes, on the embedded default.

1. the scripted operator through each task: for each a contact sheet PNG (six cameras across, key
   moments down) and an MP4 of the six cameras tiled 2 x 3, plus summary.json with the outcomes;
2. end to end (``end_to_end``), one of ``RECIPES``, printed first: collect demos, train one ACT
   policy and evaluate it with the paper's protocol; "state" (the default) on privileged sim state,
   "vital" pretraining the encoders and training visuo-tactile ACT (`vital reproduce`, one cell).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import imageio.v2 as imageio
import numpy as np

from sim_bridge import Lab, LabConfig
from sim_bridge.cameras import CAMERA_NAMES, tile
from sim_bridge.operators import run_episode
from sim_bridge.tasks import TASKS

from ..training.train import make_config, train
from .evaluate import evaluate
from .reproduce import Cell, ensure_demos, report_table, reproduce


def run_demo(out: Path, tasks: list[str] | None = None, seed: int = 0, moments: int = 5,
             height: int = 240, width: int = 320) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    summary = {}
    with Lab(LabConfig(height=height, width=width)) as lab:
        for task in tasks or list(TASKS):
            frames: list[dict[str, np.ndarray]] = []
            video_path = out / f"{task}.mp4"
            with imageio.get_writer(video_path, fps=lab.config.control_hz, codec="libx264",
                                    quality=6, macro_block_size=8) as video:
                def record(obs, goal, info):
                    frames.append(obs["images"])
                    video.append_data(tile(obs["images"], label=f"{task} step {info['step']}"))
                result = run_episode(lab, task, seed, on_step=record)
            picks = np.linspace(0, len(frames) - 1, moments).round().astype(int)
            rows = [np.hstack([frames[i][name] for name in CAMERA_NAMES]) for i in picks]
            sheet = np.vstack(rows)
            cv2.imwrite(str(out / f"{task}_contact_sheet.png"), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
            summary[task] = {**result, "video": video_path.name, "contact_sheet": f"{task}_contact_sheet.png",
                             "sheet_rows_at_steps": [int(i) + 1 for i in picks]}
            print(f"{task}: seed {seed}, {result['steps']} steps, "
                  f"{'success' if result['success'] else 'failure'} ({result['reason']}) -> {video_path}")
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


@dataclass(frozen=True)
class Recipe:
    """What `vital demo` runs end to end: demos of ``task`` (seeds 0..), one ACT cell, the paper's
    evaluation protocol on ``trials`` seeds from 1000."""

    name: str
    task: str
    modality: str
    encoders: str                    # "vital" (pretrained on the demos first) or "random"
    episodes: int
    collect: dict                    # `vital.io.collect.collect` options
    pretrain: tuple[str, ...] = ()   # `vital pretrain` overrides of the cpu profile
    train: tuple[str, ...] = ()      # `vital train act` overrides of the cpu profile
    trials: int = 10
    why: str = ""

    def describe(self, episodes: int, trials: int) -> str:
        collected = ", ".join(f"{k}={v}" for k, v in self.collect.items())
        text = f"recipe {self.name!r}: {self.task}, {episodes} scripted demos (seeds 0..{episodes - 1}; {collected}); "
        if self.encoders == "vital":
            text += f"VITaL pretraining (cpu profile + {' '.join(self.pretrain)}); "
        text += (f"ACT {self.modality} on {self.encoders} encoders (cpu profile + {' '.join(self.train)}); "
                 f"{trials} trials with the paper's protocol (2.5 mm goal noise, test pad, 300 steps, seeds 1000..)")
        return text + (f"\n  {self.why}" if self.why else "")


RECIPES = {
    # Inside the demo's 15 minutes with a policy that works (docs/results/recipe.md, session 11's
    # section): privileged simulation state (the objects' poses from /sim/object_poses, sim-only),
    # no cameras to render or encode, the stacking recipe of part 1 of issue 22 on 40 demos.
    "state": Recipe("state", "cube_stack", "state", "random", 40, dict(cameras=(), workers=2),
                    train=("steps=3000", "val_every=1000", "ensemble_k=0.01", "lr_schedule=cosine",
                           "warmup_steps=300"),
                    why="a privileged-state policy: it checks demos, trainer, actions and control in minutes, "
                        "but reads the sim's object poses, so it is no deployable policy; `--recipe vital` "
                        "runs the paper's pipeline with cameras and touch (about 21 minutes here)."),
    # The paper's pipeline at the smallest size measured to work at all: usb_plug (its holder and hub
    # stand still), DART demos, a 300-step pretraining at temperature 0.1 (at the authors' 1.0 the
    # logits of unit vectors span only [-1, 1] and 300 steps learn little), ACT on cached frozen features.
    "vital": Recipe("vital", "usb_plug", "visuotactile", "vital", 40, dict(dart_noise=0.0025, workers=2),
                    pretrain=("steps=300", "val_every=100", "temperature=0.1"),
                    train=("steps=3000", "val_every=1000", "cache_features=true", "lr=3e-4", "lr_schedule=cosine",
                           "warmup_steps=300")),
}
DEFAULT_RECIPE = "state"


def end_to_end(out: Path, recipe: str = DEFAULT_RECIPE, episodes: int | None = None,
               trials: int | None = None) -> dict:
    """The pipeline on the recipe's demos under out/bags, runs under out/grid, the report in out/;
    resumable (finished demos, encoders and checkpoints are reused)."""
    chosen = RECIPES[recipe]
    episodes = chosen.episodes if episodes is None else episodes
    trials = chosen.trials if trials is None else trials
    print(chosen.describe(episodes, trials))
    folder = ensure_demos(out / "bags", chosen.task, episodes, **chosen.collect)
    if chosen.modality != "state":
        results = reproduce(chosen.task, "cpu", bags=out / "bags", runs=out / "grid", docs=out, episodes=episodes,
                            trials=trials, grid=[Cell("act", chosen.modality, chosen.encoders)],
                            pretrain_overrides=list(chosen.pretrain), train_overrides=list(chosen.train),
                            eval_every=0,  # no rollout checks: they would double the demo's time
                            command=f"vital demo --out {out} --recipe {recipe}")
        print(report_table(chosen.task, results))
        print(f"report: {out / f'{chosen.task}_cpu.md'}")
        return results
    return _state_cell(out, chosen, folder, trials)


def _state_cell(out: Path, chosen: Recipe, folder: Path, trials: int) -> dict:
    """Train and evaluate the state cell (not a cell of the paper's grid, so not in its report)."""
    checkpoint = out / "grid" / f"act_{chosen.modality}.pt"
    record_path = out / f"{chosen.task}_act_{chosen.modality}.json"
    config = make_config("act", "cpu", chosen.modality, None, list(chosen.train))
    train("act", folder, config, checkpoint)
    result = evaluate(checkpoint, chosen.task, trials=trials, workers=2,
                      video_dir=out / "grid" / "videos" / f"act_{chosen.modality}")
    result.update(recipe=chosen.describe(len(list(folder.glob("episode_*"))), trials))
    record_path.write_text(json.dumps(result, indent=2) + "\n")
    low, high = result["wilson_95"]
    print(f"{chosen.task}, ACT {chosen.modality}: {result['success_rate'] * trials:.0f}/{trials} succeeded "
          f"({100 * result['success_rate']:.0f}%, Wilson 95% [{100 * low:.0f}%, {100 * high:.0f}%]), "
          f"milestones {result['milestones']}; record {record_path}")
    return {f"act_{chosen.modality}": result}
