"""The last weights of a finished training run, as a policy checkpoint of their own.

When rollout checks choose the checkpoint (`vital train --eval-every`, the default ``--keep best``;
the frozen grid's cells before session 29), ``<out>.pt`` holds the best-checked step's weights and
the others are deleted; the run's resume state
(``<out>.pt.resume.pt``) still holds the last step's (its EMA average, where the run keeps one).
This writes them beside the kept checkpoint, with the same configuration and statistics, so that
`vital eval` can judge the checks' choice on trials of its own:

    .venv/bin/python docs/results/analysis/final_weights.py RUN.pt OUT.pt
    vital eval --policy OUT.pt --task TASK --first-seed 2000 ...
"""

import json
import sys
from pathlib import Path

import torch

from vital.models.config import load_saved, save_atomically
from vital.training.run_files import resume_path


def final_weights(run: Path, out: Path) -> int:
    """Write ``run``'s last weights to ``out``; returns the step they come from."""
    kept = load_saved(run, "vital_policy", "policy checkpoint", "vital train")
    state = torch.load(resume_path(run), map_location="cpu", weights_only=True)
    if json.loads(state["config"]).get("steps") != state["step"]:
        raise ValueError(f"{resume_path(run)}: the run stopped at step {state['step']}; finish it first")
    # best_step: the step of the weights kept, as `vital train` records it
    metrics = {**json.loads(kept["metrics"]), "last_step": state["step"], "best_step": state["step"]}
    save_atomically({**kept, "weights": state.get("ema", state["weights"]), "metrics": json.dumps(metrics)}, out)
    return state["step"]


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    step = final_weights(Path(sys.argv[1]), Path(sys.argv[2]))
    print(f"{sys.argv[2]}: the weights of step {step} of {sys.argv[1]}")
