"""`vital view BAG`: one recorded episode for a person, as an HTML page with a scrubber or an MP4.

Each step shows the six cameras and the GelSight's LAB preview four to a row, and under them the
state (EE x, y, z, gripper width) and the goal over the whole episode with a cursor at the step.
The page is one self-contained file (the frames as JPEG, the curves as numbers, a little script):
a slider, the arrow keys and a play button move through the steps. The MP4 draws the same at
10 fps. Foxglove opens the same bags (File > Open local file: the episode's .mcap).
"""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path

import cv2
import numpy as np

from sim_bridge.cameras import tile
from sim_bridge.gelsight import lab_preview

from ..data.dataset import Preprocessing, decode_bag
from ..io import bags
from . import video
from .export import recorded_sensors

SERIES = ("x", "y", "z", "width")
PLOT_H = 160


def episode_frames(bag: Path) -> dict:
    """The episode's aligned arrays at the bag's resolution, its facts, and a tiled frame per step."""
    bag = Path(bag)
    if not bags.is_finished(bag):
        raise ValueError(f"{bag}: not a finished episode bag (no metadata.yaml)")
    cameras, image_size, tactile_size = recorded_sensors(bag)
    arrays = decode_bag(bag, Preprocessing(cameras=cameras, image_size=image_size or (1, 1),
                                           tactile_size=tactile_size or (1, 1), tactile=bool(tactile_size)))
    facts = bags.read_facts(bag)
    tiles = []
    h, w = image_size or (240, 320)
    for i in range(len(arrays["state"])):
        views = [arrays["images"][i, c] for c in range(len(cameras))]
        if tactile_size:
            views.append(cv2.resize(lab_preview(np.asarray(arrays["tactile"][i], np.float32)), (w, h),
                                    interpolation=cv2.INTER_AREA))
        names = [*cameras, *(["gelsight"] if tactile_size else [])]
        tiles.append(tile(dict(zip(names, views)), columns=4))  # rows of four: 6 cameras and the gel make two
    return {"facts": facts, "cameras": cameras, "state": np.asarray(arrays["state"]),
            "goal": np.asarray(arrays["goal"]), "tiles": tiles}


def _plot(state: np.ndarray, goal: np.ndarray, step: int, width: int) -> np.ndarray:
    """The four curves (state solid, goal thin) across ``width`` px, a cursor at ``step``."""
    panel = np.full((PLOT_H, width, 3), 255, np.uint8)
    n = len(state)
    colours = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40))
    band = PLOT_H // len(SERIES)
    xs = np.linspace(4, width - 5, n).astype(np.int32)
    for k, colour in enumerate(colours):
        top = k * band
        values = np.concatenate([state[:, k], goal[:, k]])
        low, high = float(values.min()), float(values.max())
        scale = (band - 8) / (high - low) if high > low else 0.0
        for series, thickness in ((state[:, k], 2), (goal[:, k], 1)):
            ys = (top + band - 4 - (series - low) * scale).astype(np.int32)
            cv2.polylines(panel, [np.stack([xs, ys], 1)], False, colour, thickness, cv2.LINE_AA)
        cv2.putText(panel, SERIES[k], (6, top + 12), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1, cv2.LINE_AA)
    cv2.line(panel, (int(xs[step]), 0), (int(xs[step]), PLOT_H - 1), (0, 0, 0), 1)
    return panel


def write_mp4(episode: dict, path: Path, fps: int = 10) -> int:
    """The episode as an MP4 (libx264): tiles above the curves, a frame per step; the frame count."""
    frames = []
    for i, views in enumerate(episode["tiles"]):
        sheet = np.vstack([views, _plot(episode["state"], episode["goal"], i, views.shape[1])])
        caption = f"{episode['facts'].get('task', '')} seed {episode['facts'].get('seed', '')} step {i}"
        cv2.putText(sheet, caption, (6, sheet.shape[0] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        frames.append(sheet[: sheet.shape[0] // 2 * 2, : sheet.shape[1] // 2 * 2])
    video.encode(np.stack(frames), Path(path), fps, "h264")
    return len(frames)


_PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title>
<style>body{{font:14px sans-serif;margin:12px}} #frame{{max-width:100%;image-rendering:pixelated}}
#controls{{margin:8px 0}} #step{{width:60%}} svg{{display:block;background:#fff;border:1px solid #ccc}}
table{{border-collapse:collapse}} td{{padding:0 8px 0 0}}</style></head>
<body><h3>{title}</h3>
<table>{facts}</table>
<img id="frame" alt="cameras and GelSight at the step">
<div id="controls"><button id="play">play</button>
<input id="step" type="range" min="0" max="{last}" value="0"> step <span id="label">0</span> / {last}</div>
<svg id="plot" width="{plot_w}" height="{plot_h}"></svg>
<script>
const FRAMES = {frames};
const STATE = {state};
const GOAL = {goal};
const NAMES = {names};
const COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728"];
const W = {plot_w}, H = {plot_h}, BAND = H / NAMES.length, N = STATE.length;
const svg = document.getElementById("plot"), slider = document.getElementById("step");
const x = i => 4 + (W - 8) * (N > 1 ? i / (N - 1) : 0);
function path(series, k, low, high) {{
  const s = high > low ? (BAND - 8) / (high - low) : 0;
  return series.map((row, i) => (i ? "L" : "M") + x(i).toFixed(1) + " " +
    (k * BAND + BAND - 4 - (row[k] - low) * s).toFixed(1)).join(" ");
}}
let parts = "";
NAMES.forEach((name, k) => {{
  const values = STATE.map(r => r[k]).concat(GOAL.map(r => r[k]));
  const low = Math.min(...values), high = Math.max(...values);
  parts += `<path d="${{path(STATE, k, low, high)}}" stroke="${{COLOURS[k]}}" stroke-width="2" fill="none"/>`;
  parts += `<path d="${{path(GOAL, k, low, high)}}" stroke="${{COLOURS[k]}}" stroke-width="1" fill="none" stroke-dasharray="3 2"/>`;
  parts += `<text x="6" y="${{k * BAND + 13}}" fill="${{COLOURS[k]}}">${{name}} ${{low.toFixed(3)}}..${{high.toFixed(3)}} m</text>`;
}});
svg.innerHTML = parts + '<line id="cursor" y1="0" y2="' + H + '" stroke="black"/>';
function show(i) {{
  i = Math.max(0, Math.min(N - 1, i));
  slider.value = i;
  document.getElementById("frame").src = "data:image/jpeg;base64," + FRAMES[i];
  document.getElementById("label").textContent = i;
  const cursor = document.getElementById("cursor");
  cursor.setAttribute("x1", x(i)); cursor.setAttribute("x2", x(i));
}}
slider.addEventListener("input", () => show(+slider.value));
document.addEventListener("keydown", e => {{
  if (e.key === "ArrowRight") show(+slider.value + 1);
  if (e.key === "ArrowLeft") show(+slider.value - 1);
}});
let timer = null;
document.getElementById("play").addEventListener("click", () => {{
  if (timer) {{ clearInterval(timer); timer = null; return; }}
  timer = setInterval(() => {{ if (+slider.value >= N - 1) {{ clearInterval(timer); timer = null; }}
                              else show(+slider.value + 1); }}, {interval_ms});
}});
show(0);
</script></body></html>
"""


def write_html(episode: dict, path: Path, fps: int = 10, quality: int = 80) -> int:
    """The episode as one self-contained HTML page with a scrubber; the number of steps."""
    frames = []
    for views in episode["tiles"]:
        ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(views, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
        frames.append(base64.b64encode(jpeg.tobytes()).decode())
    facts = episode["facts"]
    title = f"{facts.get('task', 'episode')} seed {facts.get('seed', '?')}"
    rows = "".join(f"<tr><td>{html.escape(str(k))}</td><td>{html.escape(str(v))}</td></tr>" for k, v in facts.items())
    width = episode["tiles"][0].shape[1]
    Path(path).write_text(_PAGE.format(
        title=html.escape(title), facts=rows, last=len(frames) - 1, frames=json.dumps(frames),
        state=json.dumps(np.round(episode["state"], 5).tolist()), goal=json.dumps(np.round(episode["goal"], 5).tolist()),
        names=json.dumps(list(SERIES)), plot_w=width, plot_h=PLOT_H, interval_ms=round(1000 / fps)))
    return len(frames)


def view(bag: Path, out: Path | None = None) -> dict:
    """Write the viewer of the episode bag ``bag`` to ``out`` (.html or .mp4; default: <bag>.html beside it)."""
    bag = Path(bag)
    out = Path(out) if out else bag.with_name(bag.name + ".html")
    if out.suffix not in (".html", ".mp4"):
        raise ValueError(f"view: --out {out} must end in .html or .mp4")
    episode = episode_frames(bag)
    steps = write_html(episode, out) if out.suffix == ".html" else write_mp4(episode, out)
    return {"bag": str(bag), "out": str(out), "steps": steps, "cameras": list(episode["cameras"]),
            "size_mb": round(out.stat().st_size / 1e6, 2)}
