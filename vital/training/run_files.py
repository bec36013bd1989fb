"""Where a training run's files go, beside its ``--out`` checkpoint: the rollout curve and the step
snapshots (the CSV log, TensorBoard events and resume state: `vital.training.train`). Paths only:
light enough for the command line to import."""

from __future__ import annotations

from pathlib import Path


def curve_paths(out: Path) -> tuple[Path, Path]:
    """(<out>.curve.csv, <out>.curve.png) of a `vital train --out` path, beside its <out>.log.csv."""
    out = Path(out)
    return out.with_suffix(".curve.csv"), out.with_suffix(".curve.png")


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
