"""Draws docs/architecture.png: vital's packages, whose imports point down, and the data
flow from teleoperation to deployment.

    .venv/bin/python docs/architecture.py
"""

from pathlib import Path

from matplotlib.figure import Figure
from matplotlib.patches import FancyBboxPatch

NODES, LAYER, SIM, FILE = "#fbeee6", "#eef3fb", "#eaf6ea", "#fff8d8"
EDGES = {NODES: "#b9743f", LAYER: "#5b7db1", SIM: "#4f9a4f", FILE: "#b59b2a"}

# (x, y, width, name, what, colour); y grows downwards, in the figure's pixels
PACKAGES = [
    (20, 45, 420, "vital_nodes", "rclpy nodes, bringup, teleop server + WebXR page, graph bench, `vital`", NODES),
    (20, 103, 205, "vital.cli", "one module per command group", LAYER),
    (235, 103, 205, "vital.bench", "lab, training, policy benchmarks", LAYER),
    (20, 161, 420, "vital.eval", "rollout protocol, curves, the paper's grid and claims, demo, videos", LAYER),
    (20, 219, 420, "vital.training", "pretraining and policy training, checkpoints, device, DDP, EMA", LAYER),
    (20, 277, 420, "vital.models", "ResNet-18 encoders, normalisation, VITaL model, ACT and DP", LAYER),
    (20, 335, 420, "vital.data", "episodes from bags, memory-mapped cache, cached features, statistics", LAYER),
    (20, 393, 420, "vital.io", "topics and QoS, CDR messages, MCAP bags (write, read, recover), collect", LAYER),
    (20, 451, 420, "sim_bridge", "MuJoCo lab: Panda + impedance control, cameras, GelSight, tasks", SIM),
]
FLOW = {
    "teleop": (480, 45, "teleop_node", "VR / keyboard / scripted", NODES),
    "sim": (680, 45, "sim_node", "Panda in MuJoCo", NODES),
    "sensors": (870, 45, "camera, gelsight", "6 cameras, strain map", NODES),
    "recorder": (680, 130, "recorder_node", "or `vital collect`", NODES),
    "bags": (680, 215, "bags/", "rosbag2 MCAP", FILE),
    "replay": (480, 215, "replay_node", "bags back on topics", NODES),
    "cache": (680, 300, "episode cache", "decoded, memory-mapped", FILE),
    "pretrain": (480, 385, "vital pretrain", "VITaL contrastive", LAYER),
    "train": (870, 385, "vital train", "ACT / Diffusion Policy", LAYER),
    "encoders": (680, 470, "encoders.pt", "vision + tactile", FILE),
    "policy": (870, 470, "policy.pt", "+ curve, log, resume", FILE),
    "node": (680, 555, "policy_node", "goals to sim_node", NODES),
    "eval": (870, 555, "vital eval", "the paper's protocol", LAYER),
}
ARROWS = [("teleop", "sim", "goals"), ("sim", "sensors", "state"), ("sim", "recorder", ""),
          ("sensors", "recorder", ""), ("recorder", "bags", ""), ("bags", "replay", ""), ("bags", "cache", ""),
          ("cache", "pretrain", ""), ("cache", "train", ""), ("pretrain", "encoders", ""),
          ("encoders", "train", ""), ("train", "policy", ""), ("policy", "node", ""), ("policy", "eval", "")]
WIDTH, HEIGHT, BOX_W, BOX_H = 1040, 620, 150, 44


def box(ax, x, y, w, h, name, what, colour) -> None:
    ax.add_patch(FancyBboxPatch((x, HEIGHT - y - h), w, h, boxstyle="round,pad=0,rounding_size=6",
                                facecolor=colour, edgecolor=EDGES[colour], linewidth=1.2))
    ax.text(x + 10, HEIGHT - y - 17, name, fontsize=10, fontweight="bold", va="center")
    ax.text(x + 10, HEIGHT - y - h + 12, what, fontsize=7.5, va="center", color="#333")


def centre(key: str) -> tuple[float, float]:
    x, y, *_ = FLOW[key]
    return x + BOX_W / 2, HEIGHT - y - BOX_H / 2


def edge_point(key: str, towards: tuple[float, float]) -> tuple[float, float]:
    """Where the line from the box's centre towards ``towards`` leaves the box."""
    cx, cy = centre(key)
    dx, dy = towards[0] - cx, towards[1] - cy
    scale = min(BOX_W / 2 / abs(dx) if dx else float("inf"), BOX_H / 2 / abs(dy) if dy else float("inf"))
    return cx + dx * scale, cy + dy * scale


def draw(out: Path) -> None:
    fig = Figure(figsize=(WIDTH / 100, HEIGHT / 100), dpi=100)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_xlim(0, WIDTH)
    ax.set_ylim(0, HEIGHT)
    ax.axis("off")
    ax.text(20, HEIGHT - 25, "Packages (every import points down)", fontsize=12, fontweight="bold")
    for x, y, w, name, what, colour in PACKAGES:
        box(ax, x, y, w, 50, name, what, colour)
    ax.text(20, HEIGHT - 530, "No rclpy below vital_nodes; sim_bridge imports nothing of ours.", fontsize=8)
    ax.text(20, HEIGHT - 548, "Checked by tests/test_layers.py: layers, circles, hidden imports.", fontsize=8)
    ax.text(480, HEIGHT - 25, "Data flow", fontsize=12, fontweight="bold")
    for x, y, name, what, colour in FLOW.values():
        box(ax, x, y, BOX_W, BOX_H, name, what, colour)
    for a, b, label in ARROWS:
        start, end = edge_point(a, centre(b)), edge_point(b, centre(a))
        ax.annotate("", xy=end, xytext=start, arrowprops=dict(arrowstyle="-|>", color="#444", lw=1.2))
        if label:
            ax.text((start[0] + end[0]) / 2, (start[1] + end[1]) / 2 + 6, label, fontsize=7.5, ha="center")
    fig.savefig(out)


if __name__ == "__main__":
    draw(Path(__file__).with_name("architecture.png"))
