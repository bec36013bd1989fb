"""Learning curves from rollouts, and the checkpoint a run keeps by them.

Every ``every`` training steps the policy's snapshot is rolled out in the lab with the paper's
protocol (`vital.eval.evaluate.evaluate`: goal noise, the test gel pad, seeded trials, in worker
processes) and the result becomes one `CurvePoint`: success rate with its Wilson 95% interval, how
many trials reached each of the task's milestones, the validation loss at that step, the mean
episode length and the snapshot file evaluated. Points go to ``<out>.curve.csv`` (one row each,
rewritten atomically, so the file stays valid when a run is killed and resumed) and are drawn in
``<out>.curve.png``. The run keeps one point's checkpoint as its output, by the check's rule
(``keep``): ``best``, the highest success rate, the later step on a tie (more training at the same
success); or ``last``, the last step's weights, the checks only drawing the curve. A check of 10
trials is too coarse to choose between checkpoints by (its Wilson interval at 7/10 is [0.40, 0.89]):
the best of two such checks kept a rect_stack DP cell's step 5000 on 9/10 against 7/10 at 10000, and
on 40 protocol trials the step-10000 weights stacked 36 to its 26 (docs/results/recipe.md, session 28).

The curve's trial seeds start at 5000: apart from the demos' (0, 1, ...) and `vital eval`'s
(1000, ...), so that choosing a checkpoint on the curve never tunes on the final evaluation's seeds.

`curve_from_checkpoints` builds (or resumes) the same curve afterwards from a run's saved
checkpoint files: the ``vital curve`` command (`vital.cli.learning`).
"""

from __future__ import annotations

import csv
import inspect
import json
import math
import numbers
import warnings
from dataclasses import dataclass, field
from pathlib import Path

from sim_bridge.tasks import TASKS

from ..models.config import load_saved
from ..training.run_files import curve_paths
from .evaluate import evaluate
from .protocol import CURVE_SEED, KEEP_RULES, PADS

STAGE_PREFIX = "stage_"
FIELDS = ("step", "trials", "successes", "success_rate", "wilson_low", "wilson_high", "val_loss", "mean_length",
          "checkpoint")


def _integer(value) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


@dataclass(frozen=True)
class RolloutCheck:
    """Rollout evaluation during training, with the paper's protocol.

    task: the lab task to roll out in (usb_plug, rect_stack, cube_stack).
    every: training steps between evaluations (>= 1).
    trials: rollouts per evaluation (default 20, the paper's).
    noise: std of the Gaussian noise on the goal position, in metres (default 0.0025 = 2.5 mm, the paper's).
    pad: gel pad the trials run on, ``train`` or ``test`` (default ``test``, the paper's pad swap).
    first_seed: trial seeds are first_seed, first_seed + 1, ... (default 5000: apart from the demos'
        0.. and `vital eval`'s 1000.., so choosing a checkpoint never tunes on the final evaluation's seeds).
    max_steps: step limit of a trial at 10 Hz (default 300 = 30 s, the lab's).
    workers: evaluation worker processes (default 2).
    overrides: deployment settings the rollouts run the checkpoints with (``key=value``, as
        `vital eval --set`; default none: each checkpoint's own).
    keep: which checkpoint the run keeps (`kept_point`): ``best`` (default: the highest success, the
        later step on a tie) or ``last`` (the last step's weights; the checks draw the curve only).
    """

    task: str
    every: int
    trials: int = 20
    noise: float = 0.0025
    pad: str = "test"
    first_seed: int = CURVE_SEED
    max_steps: int = 300
    workers: int = 2
    overrides: tuple[str, ...] = ()
    keep: str = "best"

    def __post_init__(self) -> None:
        if self.task not in TASKS:
            raise ValueError(f"RolloutCheck.task: unknown task {self.task!r}; valid tasks: {', '.join(TASKS)}")
        for name, low in (("every", 1), ("trials", 1), ("first_seed", 0), ("max_steps", 1), ("workers", 1)):
            value = getattr(self, name)
            if not _integer(value) or value < low:
                raise ValueError(f"RolloutCheck.{name} must be an integer >= {low}, got {value!r}")
        if not isinstance(self.noise, numbers.Real) or isinstance(self.noise, bool) or not math.isfinite(self.noise) \
                or self.noise < 0:
            raise ValueError(f"RolloutCheck.noise must be a finite std >= 0 (m), got {self.noise!r}")
        if self.pad not in PADS:
            raise ValueError(f"RolloutCheck.pad must be one of {', '.join(PADS)}, got {self.pad!r}")
        if self.keep not in KEEP_RULES:
            raise ValueError(f"RolloutCheck.keep must be one of {', '.join(KEEP_RULES)}, got {self.keep!r}")

    def protocol(self) -> dict:
        """The fields that make two curves comparable (for records beside the curve)."""
        protocol = {"task": self.task, "trials": self.trials, "noise": self.noise, "pad": self.pad,
                    "first_seed": self.first_seed, "max_steps": self.max_steps}
        return {**protocol, "overrides": list(self.overrides)} if self.overrides else protocol

    def record(self, out: Path, snapshot: Path, step: int, val_loss: float, device: str = "cpu",
               title: str = "", log=print) -> tuple[CurvePoint, CurvePoint]:
        """What the training loop does at an evaluation step: roll ``snapshot`` out, add its point to
        <out>.curve.csv (read afresh, so a resumed run continues its curve), redraw <out>.curve.png;
        returns (the new point, the point the run keeps by ``keep``). The checkpoint to keep as
        ``out`` is ``kept.checkpoint``: the new snapshot when ``kept.step == step``, and (rule
        ``best``) an earlier one when a resumed run re-evaluated the step that had been best and it
        did worse this time."""
        csv_path, png_path = curve_paths(out)
        point = rollout_point(self, snapshot, step, val_loss, device)
        append_point(csv_path, point)
        points = read_curve(csv_path)
        plot_curve(points, png_path, title or Path(out).stem, self.keep)
        kept = kept_point(points, self.keep)
        log(f"step {step}: rollout success {point.successes}/{point.trials} "
            f"[{point.wilson_low:.2f}, {point.wilson_high:.2f}]"
            + "".join(f", {name} {count}" for name, count in point.stages.items())
            + f"; kept ({self.keep}): step {kept.step} ({kept.successes}/{kept.trials})")
        return point, kept


@dataclass(frozen=True)
class CurvePoint:
    step: int
    trials: int
    successes: int
    success_rate: float
    wilson_low: float
    wilson_high: float
    stages: dict[str, int] = field(hash=False)  # task milestone -> trials that reached it (evaluate's "milestones")
    val_loss: float  # nan when there is no validation set
    mean_length: float  # mean trial length, steps
    checkpoint: str  # the snapshot file that was evaluated


def checkpoint_metrics(path: Path) -> dict:
    """The metrics a `vital train` checkpoint was saved with (`save_policy`), without building the model."""
    return json.loads(load_saved(path, "vital_policy", "policy checkpoint", "vital train")["metrics"])


# --- one point -----------------------------------------------------------------------------------

def _evaluate_kwargs(check: RolloutCheck, device) -> dict:
    kwargs = dict(trials=check.trials, noise=check.noise, pad=check.pad, first_seed=check.first_seed,
                  workers=check.workers, max_steps=check.max_steps)
    if check.overrides:
        kwargs["overrides"] = tuple(check.overrides)
    if "device" in inspect.signature(evaluate).parameters:
        kwargs["device"] = device
    elif device not in (None, "cpu"):
        warnings.warn(f"vital.eval.evaluate.evaluate takes no device: curve rollouts run on the CPU, not {device!r}",
                      stacklevel=3)
    return kwargs


def point_from_summary(summary: dict, step: int, val_loss: float, checkpoint) -> CurvePoint:
    """A curve point from an `evaluate` summary."""
    low, high = summary["wilson_95"]
    return CurvePoint(step=int(step), trials=int(summary["trials"]),
                      successes=sum(bool(t["success"]) for t in summary["per_trial"]),
                      success_rate=float(summary["success_rate"]), wilson_low=float(low), wilson_high=float(high),
                      stages={str(k): int(v) for k, v in summary["milestones"].items()},
                      val_loss=float(val_loss), mean_length=float(summary["mean_episode_length"]),
                      checkpoint=str(checkpoint))


def rollout_point(check: RolloutCheck, policy_path, step: int, val_loss: float, device: str = "cpu") -> CurvePoint:
    """Roll the checkpoint at ``policy_path`` out with ``check``'s protocol; its point at ``step``.
    ``device`` goes to `evaluate` where it takes one (otherwise the rollouts run on the CPU)."""
    summary = evaluate(Path(policy_path), check.task, **_evaluate_kwargs(check, device))
    return point_from_summary(summary, step, val_loss, policy_path)


# --- the CSV -------------------------------------------------------------------------------------

def _row(point: CurvePoint) -> dict:
    row = {"step": point.step, "trials": point.trials, "successes": point.successes,
           "success_rate": repr(float(point.success_rate)), "wilson_low": repr(float(point.wilson_low)),
           "wilson_high": repr(float(point.wilson_high)), "val_loss": repr(float(point.val_loss)),
           "mean_length": repr(float(point.mean_length)), "checkpoint": point.checkpoint}
    row.update({STAGE_PREFIX + name: count for name, count in point.stages.items()})
    return row


def _point(row: dict, where: str) -> CurvePoint:
    try:
        if None in row or any(row.get(name) in (None, "") for name in FIELDS[:-1]):
            raise ValueError("wrong number of fields")
        return CurvePoint(step=int(row["step"]), trials=int(row["trials"]), successes=int(row["successes"]),
                          success_rate=float(row["success_rate"]), wilson_low=float(row["wilson_low"]),
                          wilson_high=float(row["wilson_high"]),
                          stages={k[len(STAGE_PREFIX):]: int(v) for k, v in row.items()
                                  if k.startswith(STAGE_PREFIX) and v not in (None, "")},
                          val_loss=float(row["val_loss"]), mean_length=float(row["mean_length"]),
                          checkpoint=row["checkpoint"] or "")
    except (TypeError, ValueError) as error:
        raise ValueError(f"{where}: not a curve row ({error})") from None


def read_curve(csv_path) -> list[CurvePoint]:
    """The points of a curve CSV in step order; [] when the file is missing."""
    path = Path(csv_path)
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        missing = [name for name in FIELDS if name not in (reader.fieldnames or [])]
        if missing:
            raise ValueError(f"{path}: not a curve CSV (no column {', '.join(missing)})")
        points = [_point(row, f"{path} line {reader.line_num}") for row in reader]
    return sorted(points, key=lambda p: p.step)


def write_curve(csv_path, points) -> None:
    """Write the whole curve (one row per point, in step order), atomically: a run killed mid-write
    leaves the previous file. Stage columns are every stage any point has, in first-seen order; a
    point without one leaves its cell empty."""
    path = Path(csv_path)
    points = sorted(points, key=lambda p: p.step)
    stages = list(dict.fromkeys(STAGE_PREFIX + name for p in points for name in p.stages))
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial")
    with open(partial, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=[*FIELDS, *stages], restval="")
        writer.writeheader()
        writer.writerows(_row(p) for p in points)
    partial.replace(path)


def append_point(csv_path, point: CurvePoint) -> None:
    """Add one point to a curve CSV, creating it (with its header) on first use. A point at a step
    the file already holds replaces that row (a resumed run that evaluates the step again); a stage
    the header lacks becomes a new column. The file is rewritten atomically, so it stays valid."""
    points = [p for p in read_curve(csv_path) if p.step != point.step]
    write_curve(csv_path, [*points, point])


def best_point(points) -> CurvePoint | None:
    """The point with the highest success rate; on a tie the later step; None for no points."""
    points = list(points)
    return max(points, key=lambda p: (p.success_rate, p.step)) if points else None


def kept_point(points, keep: str = "best") -> CurvePoint | None:
    """The point whose checkpoint a run keeps by the rule ``keep`` (`KEEP_RULES`): ``best_point``,
    or the last step's; None for no points."""
    if keep not in KEEP_RULES:
        raise ValueError(f"checkpoint rule {keep!r}: must be one of {', '.join(KEEP_RULES)}")
    points = list(points)
    if keep == "best" or not points:
        return best_point(points)
    return max(points, key=lambda p: p.step)


# --- the figure ----------------------------------------------------------------------------------

def plot_curve(points, png_path, title: str = "", keep: str = "best") -> None:
    """Rollout success rate with its Wilson 95% band against the training step (left axis), the
    fraction of trials that reached each task milestone (dotted, left axis), the validation loss
    (right axis) and a star on the point kept by the rule ``keep``."""
    from matplotlib.figure import Figure  # no pyplot: no global state, no display needed (Agg canvas)

    points = sorted(points, key=lambda p: p.step)
    fig = Figure(figsize=(7.5, 5.0), dpi=120, layout="constrained")
    ax = fig.add_subplot()
    ax.set_xlabel("training step")
    ax.set_ylabel("rollout success rate (Wilson 95%)")
    ax.set_ylim(-0.02, 1.05)
    ax.grid(alpha=0.3)
    trials = sorted({p.trials for p in points})
    if trials:
        per = f"{trials[0]}" if len(trials) == 1 else f"{trials[0]}-{trials[-1]}"
        subtitle = f"{per} trials per point"
    else:
        subtitle = "no rollout evaluations yet"
        ax.text(0.5, 0.5, subtitle, ha="center", va="center", transform=ax.transAxes)
    ax.set_title(f"{title}\n{subtitle}" if title else subtitle, fontsize=9)
    handles = []
    if points:
        steps = [p.step for p in points]
        rates = [p.success_rate for p in points]
        band = ax.fill_between(steps, [p.wilson_low for p in points], [p.wilson_high for p in points],
                               color="tab:blue", alpha=0.18, linewidth=0, label="Wilson 95% interval")
        ax.errorbar(steps, rates, yerr=[[r - p.wilson_low for r, p in zip(rates, points)],
                                        [p.wilson_high - r for r, p in zip(rates, points)]],
                    fmt="none", ecolor="tab:blue", alpha=0.5, capsize=2, linewidth=0.8)
        (line,) = ax.plot(steps, rates, "o-", color="tab:blue", linewidth=2, markersize=4, label="success rate")
        handles += [line, band]
        stage_names = list(dict.fromkeys(name for p in points for name in p.stages))
        colours = ["tab:green", "tab:purple", "tab:brown", "tab:olive", "tab:cyan", "tab:pink"]
        for k, name in enumerate(stage_names):
            have = [p for p in points if name in p.stages and p.trials]
            (stage,) = ax.plot([p.step for p in have], [p.stages[name] / p.trials for p in have], ":",
                               marker=".", color=colours[k % len(colours)], linewidth=1.2,
                               label=f"reached {name.replace('_', ' ')}")
            handles.append(stage)
        kept = kept_point(points, keep)
        (star,) = ax.plot([kept.step], [kept.success_rate], "*", color="gold", markeredgecolor="black",
                          markersize=15, zorder=5,
                          label=f"kept ({keep}): step {kept.step} ({kept.successes}/{kept.trials})")
        handles.append(star)
        losses = [(p.step, p.val_loss) for p in points if math.isfinite(p.val_loss)]
        if losses:
            right = ax.twinx()
            (loss,) = right.plot(*zip(*losses), "s--", color="tab:red", markersize=3, linewidth=1,
                                 label="validation loss")
            right.set_ylabel("validation loss", color="tab:red")
            right.tick_params(axis="y", colors="tab:red")
            handles.append(loss)
        if len(set(steps)) == 1:
            ax.set_xlim(steps[0] - 1, steps[0] + 1)
        fig.legend(handles=handles, fontsize=7, loc="outside lower center", ncols=min(len(handles), 4))
    Path(png_path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png_path)


# --- during training and afterwards --------------------------------------------------------------

def curve_from_checkpoints(check: RolloutCheck, checkpoints: list[Path], out_csv, device: str = "cpu",
                           log=print) -> list[CurvePoint]:
    """Evaluate each checkpoint file at the step its metrics record (``last_step``) and add it to
    ``out_csv``; steps the CSV holds already are skipped (resumable), as are repeated steps. Writes
    the figure beside it (``out_csv`` with a .png suffix); returns the whole curve in step order."""
    csv_path = Path(out_csv)
    done = {p.step for p in read_curve(csv_path)}
    for path in checkpoints:
        metrics = checkpoint_metrics(path)
        if not _integer(metrics.get("last_step")):
            raise ValueError(f"{path}: its metrics record no last_step (not saved by a `vital train` evaluation step)")
        step = int(metrics["last_step"])
        if step in done:
            log(f"step {step}: in {csv_path} already, skipped ({path})")
            continue
        point = rollout_point(check, path, step, float(metrics.get("val_loss", math.nan)), device)
        append_point(csv_path, point)
        done.add(step)
        log(f"step {step}: rollout success {point.successes}/{point.trials} "
            f"[{point.wilson_low:.2f}, {point.wilson_high:.2f}] ({path})")
    points = read_curve(csv_path)
    plot_curve(points, csv_path.with_suffix(".png"), f"{check.task}: {csv_path.stem}", check.keep)
    return points
