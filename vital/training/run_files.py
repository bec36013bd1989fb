"""Where a training run's files go, beside its ``--out`` checkpoint: the rollout curve and the step
snapshots (the CSV log, TensorBoard events and resume state: `vital.training.train`). Paths only:
light enough for the command line to import."""

from __future__ import annotations

from pathlib import Path


def curve_paths(out: Path) -> tuple[Path, Path]:
    """(<out>.curve.csv, <out>.curve.png) of a `vital train --out` path, beside its <out>.log.csv."""
    out = Path(out)
    return out.with_suffix(".curve.csv"), out.with_suffix(".curve.png")


def resume_path(out: Path) -> Path:
    """<out>.resume.pt: the state an interrupted run resumes from (kept once it finishes)."""
    out = Path(out)
    return out.with_name(out.name + ".resume.pt")


def log_paths(out: Path) -> tuple[Path, Path]:
    """(<out stem>.log.csv, <out>.tb): the CSV log and the TensorBoard events' folder."""
    out = Path(out)
    return out.with_suffix(".log.csv"), out.with_name(out.name + ".tb")


def run_files(out: Path) -> list[Path]:
    """Every file (and folder) of the run at ``out`` that exists: the checkpoint, its resume state,
    logs, curve and step snapshots."""
    out = Path(out)
    paths = [out, resume_path(out), *log_paths(out), *curve_paths(out), *run_snapshots(out)]
    return [path for path in paths if path.exists()]


def snapshot_path(out: Path, step: int) -> Path:
    """Where a run's snapshot at ``step`` is kept: <out stem>.step0000100<out suffix>."""
    out = Path(out)
    return out.with_name(f"{out.stem}.step{step:07d}{out.suffix}")


def run_snapshots(out: Path) -> list[Path]:
    """A run's step snapshots (`snapshot_path`) that exist, in step order."""
    out = Path(out)
    found = []
    for path in out.parent.glob(f"{out.stem}.step*{out.suffix}"):
        digits = path.name[len(out.stem) + len(".step"):len(path.name) - len(out.suffix)]
        if digits.isdigit():
            found.append((int(digits), path))
    return [path for _, path in sorted(found)]
