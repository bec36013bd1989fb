"""The recipes `vital reproduce --recipe` runs the paper's grid with: what the demos, the pretraining
and each policy's cells get beyond the profile's settings, per task.

- ``profile``: the profile as it stands (the grids of docs/results/<task>_cpu.* were run with it:
  the cpu profile's 3000 steps of batch 8, encoders fine-tuned, demos without corrective noise).
- ``frozen``: issue 22's recipe (docs/results/recipe.md), the one measured to reach the paper's
  success rates on this machine: DART demos (2.5 mm of corrective noise on the executed goals), the
  encoders frozen and their features cached, longer training on a cosine schedule. On usb_plug
  both policies pool layer4 globally; on the stacking tasks both read 32 learned keypoints per
  camera from layer1. Diffusion Policy keeps an EMA of its weights and, on the stacking tasks,
  denoises goals relative to the EE in batches of 32 (session 27: pooled layer4 at batch 8 stacked
  0/20 on rect_stack); it trains 10000 steps, on cube_stack 20000 (session 34: the grid's cube DP
  cells run at 10000 are trained again). Random and VITaL encoders are frozen alike, so each pair
  of cells gets the same compute; the paper fine-tunes both, so here pretraining's gain is what the
  features carry.
  Each cell keeps its last step's weights (``keep="last"``; its two rollout checks draw the curve):
  until session 29 it kept the better of the two 10-trial checks, which chose the last step in 21
  of the 22 cells run by then and, in the 22nd (rect_stack DP vision, VITaL), step 5000 on 9/10
  against 7/10, whose weights then stacked 26 of 40 protocol trials to the last step's 36
  (docs/results/recipe.md, session 28). A record kept by the old rule counts as the recipe's when
  the checkpoint it kept is the last step's.

A cell's record keeps the training overrides it was run with (``train_overrides``) and the step of
the checkpoint it kept: `vital reproduce` trains again a cell recorded with other overrides than the
run gives, or whose kept checkpoint is not the one the recipe's rule (``keep``) keeps on its curve,
and until then the report marks it and leaves it out of the chart and the claims.

Files: a grid of recipe R is docs/results/<task>_<profile>_<R>.json (.md, .png), its runs under
runs/reproduce/<task>_<profile>_<R>; the ``profile`` recipe keeps the names without the suffix.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .protocol import KEEP_RULES

STACKING_TASKS = ("cube_stack", "rect_stack")
# both policies read 32 learned keypoints per camera from layer1 on the stacking tasks; DP denoises
# goals relative to the EE in batches of 32
STACKING_TRAIN = ("act:keypoints=32", "act:keypoint_layer=1", "act:ensemble_k=0.01",
                  "diffusion:relative_actions=true", "diffusion:keypoints=32", "diffusion:keypoint_layer=1",
                  "diffusion:batch_size=32")


@dataclass(frozen=True)
class GridRecipe:
    """One way of running the grid. Overrides are `key=value` of the profile's configs; train ones
    may be `act:key=value` or `diffusion:key=value` (`vital.eval.reproduce.overrides_for`)."""

    name: str
    summary: str
    collect: dict = field(default_factory=dict)      # `vital.io.collect.collect` options of the demos
    pretrain: tuple[str, ...] = ()
    train: tuple[str, ...] = ()                      # every task
    train_by_task: dict = field(default_factory=dict)  # task -> more train overrides
    checks: int = 4                                  # rollout checks per cell's training (at steps/checks, ...)
    keep: str = "best"                               # the checkpoint a cell keeps (`vital.eval.curves.kept_point`)

    def __post_init__(self) -> None:
        if self.keep not in KEEP_RULES:
            raise ValueError(f"grid recipe {self.name!r}: keep must be one of {', '.join(KEEP_RULES)}, "
                             f"got {self.keep!r}")

    def train_overrides(self, task: str) -> list[str]:
        return [*self.train, *self.train_by_task.get(task, ())]

    def files(self, task: str, profile: str) -> str:
        """The stem of the grid's record, report and chart (and of its default runs folder)."""
        return f"{task}_{profile}" if self.name == "profile" else f"{task}_{profile}_{self.name}"

    def describe(self, task: str) -> str:
        parts = [f"{self.name}: {self.summary}"]
        if self.collect:
            parts.append("demos: " + ", ".join(f"{k}={v}" for k, v in self.collect.items()))
        if self.pretrain:
            parts.append("pretraining: " + " ".join(self.pretrain))
        if self.train_overrides(task):
            parts.append("training: " + " ".join(self.train_overrides(task)))
        parts.append(f"kept checkpoint: {'the last step' if self.keep == 'last' else 'the best rollout check'}")
        return "; ".join(parts)


GRID_RECIPES = {
    "profile": GridRecipe("profile", "the profile's own settings"),
    "frozen": GridRecipe(
        "frozen", "issue 22's recipe: DART demos, frozen encoders with cached features, longer training",
        collect={"dart_noise": 0.0025},
        train=("cache_features=true", "val_every=1000",
               "act:steps=8000", "act:lr=3e-4", "act:lr_schedule=cosine", "act:warmup_steps=500",
               "diffusion:steps=10000", "diffusion:ema_decay=0.999"),
        train_by_task={"rect_stack": STACKING_TRAIN,
                       # DP's transport (the cube carried over the base) needs twice the steps: 21/40
                       # at 10000, 37/40 and 35/40 at 20000 with two training seeds (sessions 33-34).
                       # Appended (the last value wins), so the other cells' recorded overrides stay the recipe's
                       "cube_stack": (*STACKING_TRAIN, "diffusion:steps=20000")},
        checks=2, keep="last"),
}
DEFAULT_GRID_RECIPE = "profile"


def grid_recipe(name: str) -> GridRecipe:
    try:
        return GRID_RECIPES[name]
    except KeyError:
        raise ValueError(f"unknown grid recipe {name!r}; valid: {', '.join(GRID_RECIPES)}") from None
