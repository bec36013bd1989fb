"""`vital demo`: the lab and the whole pipeline, in minutes, on the embedded default.

1. the scripted operator through each task: for each a contact sheet PNG (six cameras across, key
   moments down) and an MP4 of the six cameras tiled 2 x 3, plus summary.json with the outcomes;
2. end to end (``end_to_end``): collect a few usb_plug demos, VITaL-pretrain the encoders, train
   one policy (ACT, visuo-tactile, on the pretrained encoders), evaluate a few trials with the
   paper's protocol and print the table: `vital reproduce` on a one-cell grid with short runs.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import imageio.v2 as imageio
import numpy as np

from sim_bridge import Lab, LabConfig
from sim_bridge.cameras import CAMERA_NAMES
from sim_bridge.operators import run_episode
from sim_bridge.tasks import TASKS


def tile(images: dict[str, np.ndarray], columns: int = 3, label: str = "") -> np.ndarray:
    """Images of one size (camera images, in camera order) tiled row by row in the dict's order,
    each captioned with its name; ``label`` along the bottom."""
    frames = []
    for name, image in images.items():
        frame = image.copy()
        cv2.putText(frame, name, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        frames.append(frame)
    rows = [np.hstack(frames[i:i + columns]) for i in range(0, len(frames), columns)]
    sheet = np.vstack(rows)
    if label:
        cv2.putText(sheet, label, (6, sheet.shape[0] - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                    (255, 255, 0), 1, cv2.LINE_AA)
    return sheet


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


# Short runs of the cpu profile, so that the demo ends within 15 minutes even on the slowest 2-core
# machine seen (13 min there; docs/benchmarks.md); `vital reproduce` uses the profile's own lengths.
DEMO_PRETRAIN = ["steps=150", "val_every=50"]
DEMO_TRAIN = ["steps=400", "val_every=100"]


def end_to_end(out: Path, episodes: int = 10, trials: int = 4) -> dict:
    """The pipeline on ``episodes`` demos under out/bags, results under out/grid, the report in out/."""
    from .reproduce import Cell, report_table, reproduce

    results = reproduce("usb_plug", "cpu", bags=out / "bags", runs=out / "grid", docs=out, episodes=episodes,
                        trials=trials, grid=[Cell("act", "visuotactile", "vital")],
                        pretrain_overrides=DEMO_PRETRAIN, train_overrides=DEMO_TRAIN,
                        eval_every=0,  # no rollout checks: they would double the demo's time
                        command=f"vital demo --out {out}  (end to end: {episodes} demos, {trials} trials)")
    print(report_table("usb_plug", results))
    print(f"report: {out / 'usb_plug_cpu.md'}")
    return results
