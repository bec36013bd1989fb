"""`vital reproduce`: the paper's experiment grid for one task, end to end and resumable.

    vital reproduce --task usb_plug --profile cpu [--recipe frozen]

1. demos: reuses the finished bags under <bags>/<task>, collecting seeds 0, 1, ... that are
   missing until there are ``--episodes`` (100), in ``--workers`` processes;
2. VITaL pretraining of the encoders on them (<runs>/encoders.pt);
3. one cell per (policy, modality, encoders): ACT and Diffusion Policy x vision / visuotactile /
   tactile x random / VITaL initialisation, trained (<runs>/<cell>.pt) and evaluated with the
   paper's protocol (20 trials, 2.5 mm goal noise, the test gel pad);
4. docs/results/<task>_<profile>.md (the table beside the paper's numbers) and a bar chart.

A recipe (`vital.eval.grid_recipes`) says what the demos, the pretraining and the cells get beyond
the profile; a grid of any recipe but ``profile`` has its own files, <task>_<profile>_<recipe>.*.

Each evaluated cell's record (summary and per-trial records) goes into docs/results/<task>_<profile>.json
as soon as it is measured, with the training overrides it was run with. That file is committed, so
the grid resumes from it on any machine: a cell evaluated with the same protocol and overrides is
skipped, a half-trained one continues from its resume file in <runs>, demos are collected and the
encoders pretrained only while a cell that needs them is left, and the report is rewritten from
whatever cells are finished.
"""

from __future__ import annotations

import json
import math
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from ..io import bags as bagfiles
from ..io.collect import collect
from ..models.policies.base import PAPER_MODALITIES as MODALITIES
from ..models.config import resumable, to_json
from ..models.pretraining.configuration_pretraining import make_config as pretrain_config
from ..training.pretrain import pretrain
from ..training.run_files import curve_paths, resume_path, run_files
from ..training.train import make_config as train_config
from ..training.train import train
from .claims import PAPER, PAPER_STRAIN_CHANGE, claims_table, signed_percent
from .curves import CurvePoint, RolloutCheck, kept_point, read_curve
from .evaluate import evaluate
from .grid_recipes import DEFAULT_GRID_RECIPE, GridRecipe, grid_recipe

POLICIES = ("act", "diffusion")
INITS = ("random", "vital")
# The order cells run in: the paper's main comparisons first, so that a cut-short grid still
# answers the headline questions (vision-only with and without pretraining, then visuo-tactile).
ORDER = [(p, m) for m in MODALITIES for p in POLICIES]


@dataclass(frozen=True)
class Cell:
    policy: str
    modality: str
    init: str

    @property
    def name(self) -> str:
        return f"{self.policy}_{self.modality}_{self.init}"


def cells(policies=POLICIES, modalities=MODALITIES, inits=INITS) -> list[Cell]:
    for name, valid, given in (("policy", POLICIES, policies), ("modality", MODALITIES, modalities),
                               ("encoders", INITS, inits)):
        unknown = sorted(set(given) - set(valid))
        if unknown:
            raise ValueError(f"unknown {name} {', '.join(unknown)}; valid: {', '.join(valid)}")
    return [Cell(p, m, i) for p, m in ORDER if p in policies and m in modalities
            for i in INITS if i in inits]


def ensure_demos(bags: Path, task: str, episodes: int, log=print, **collect_options) -> Path:
    """<bags>/<task> with at least ``episodes`` finished bags: missing seeds 0, 1, ... are collected
    (``collect_options``: `vital.io.collect.collect`'s cameras, dart_noise, workers, ...). With
    ``dart_noise`` given, bags found there that were collected with other noise are refused."""
    folder = Path(bags) / task
    found = [bagfiles.read_metadata(p).get("custom_data", {}) for p in bagfiles.scan(folder)["finished"]] \
        if folder.is_dir() else []
    if "dart_noise" in collect_options:
        asked = float(collect_options["dart_noise"])
        other = sorted({float(c.get("dart_noise", 0.0)) for c in found} - {asked})
        if other:
            raise ValueError(f"{folder}: demos collected with DART noise {', '.join(f'{x:g}' for x in other)} m "
                             f"where {asked:g} m is asked for; give another bags folder")
    have = {int(c.get("seed", -1)) for c in found}
    missing, seed = [], 0
    while len(have) + len(missing) < episodes:
        if seed not in have:
            missing.append(seed)
        seed += 1
    if not missing:
        log(f"reusing {len(have)} demonstrations under {folder}")
        return folder
    log(f"collecting {len(missing)} demonstrations of {task} ({len(have)} found under {folder})")
    runs = []  # the missing seeds as runs of consecutive ones, one `collect` each
    for seed in missing:
        if runs and seed == runs[-1][0] + runs[-1][1]:
            runs[-1][1] += 1
        else:
            runs.append([seed, 1])
    for first, count in runs:
        collect(task, count, Path(bags), first_seed=first, progress=False, **collect_options)
    return folder


def default_runs(task: str, profile: str, recipe: str = DEFAULT_GRID_RECIPE) -> Path:
    return Path("runs/reproduce") / grid_recipe(recipe).files(task, profile)


def reproduce(task: str, profile: str, bags: Path = Path("bags"), runs: Path | None = None,
              docs: Path = Path("docs/results"), episodes: int = 100, trials: int = 20, noise: float = 0.0025,
              pad: str = "test", max_steps: int = 300, workers: int = 2, grid: list[Cell] | None = None,
              pretrain_overrides: list[str] | None = None, train_overrides: list[str] | None = None,
              cache_dir: Path | None = None, video: bool = True, command: str = "", log=print,
              device: str = "auto", eval_every: int | None = None, eval_trials: int = 10,
              recipe: str = DEFAULT_GRID_RECIPE) -> dict:
    """Run (or resume) the grid of ``recipe``; returns {cell name: evaluation record} of the grid's
    cells. With ``video`` the first trial of each cell is filmed to <runs>/videos/<cell>/. The
    overrides given are applied after the recipe's.

    Each cell's training is rolled out every ``eval_every`` steps (None: the recipe's number of
    checks spread over its steps; 0: never, keeping the lowest validation loss) with ``eval_trials``
    trials on the curve's own seeds (`vital.eval.curves`, 5000..), and the checkpoint the recipe's
    rule keeps (``keep``: the highest rollout success, or the last step's) is the one evaluated on
    the protocol's seeds (1000..); the curve goes into the cell's record."""
    chosen = grid_recipe(recipe)
    runs = Path(runs or default_runs(task, profile, recipe))
    grid = cells() if grid is None else grid
    store_path = Path(docs) / f"{chosen.files(task, profile)}.json"
    store = load_store(store_path)
    protocol = {"task": task, "trials": trials, "noise": noise, "pad": pad, "max_steps": max_steps}
    settings = {cell.name: cell_overrides(chosen, task, cell.policy, train_overrides) for cell in grid}
    todo, superseded = [], {}  # superseded: cell name -> whether its old run's files must go aside
    for cell in grid:
        recorded = store["cells"].get(cell.name)
        if recorded is None or recorded.get("protocol") != protocol:
            todo.append(cell)
        elif recorded.get("train_overrides") != settings[cell.name]:
            log(f"{cell.name}: recorded with the training overrides {recorded.get('train_overrides')}, "
                f"this run gives {settings[cell.name]}: trained again")
            todo.append(cell)
            superseded[cell.name] = False
        elif not kept_as_recipe(recorded, chosen):
            log(f"{cell.name}: its record kept the checkpoint of step {recorded['train'].get('best_step')}, the "
                f"recipe's rule ({chosen.keep}) keeps step {_rule_step(recorded, chosen)}: trained again")
            todo.append(cell)
            superseded[cell.name] = True  # the same configuration: its finished run would only resume
        else:
            log(f"{cell.name}: evaluated already ({store_path}), skipped")
    if todo:
        runs.mkdir(parents=True, exist_ok=True)
        folder = ensure_demos(bags, task, episodes, log, **{"workers": workers, **chosen.collect})
        encoders, pretraining = runs / "encoders.pt", None
        if any(cell.init == "vital" for cell in todo):
            pretraining = _pretrained(folder, profile, [*chosen.pretrain, *(pretrain_overrides or [])], encoders,
                                      cache_dir, log, device)
            stored = store["pretraining"]
            if stored and _outcome(stored) != _outcome(pretraining):
                log(f"warning: these encoders (retrieval top-1 {pretraining['retrieval_top1_after']:.4f}, val loss "
                    f"{pretraining['val_loss_after']:.4f}) differ from the ones of the cells already in {store_path} "
                    f"({stored['retrieval_top1_after']:.4f}, {stored['val_loss_after']:.4f}); each cell's record "
                    f"names its own")
        for cell in todo:
            checkpoint = runs / f"{cell.name}.pt"
            config = train_config(cell.policy, profile, cell.modality, encoders if cell.init == "vital" else None,
                                  settings[cell.name])
            if cell.name in superseded:
                _set_aside_other_run(checkpoint, config, log, always=superseded[cell.name])
            every = max(1, config.steps // chosen.checks) if eval_every is None else eval_every
            check = (RolloutCheck(task=task, every=every, trials=eval_trials, noise=noise, pad=pad,
                                  max_steps=max_steps, workers=workers, keep=chosen.keep) if every else None)
            resumed = resume_path(checkpoint).is_file()  # its wall clock then counts only the rest
            started = time.monotonic()
            metrics = train(cell.policy, folder, config, checkpoint, cache_dir=cache_dir, log=log, device=device,
                            rollouts=check)
            trained = time.monotonic()
            log(f"{cell.name}: evaluating {trials} trials")
            result = evaluate(checkpoint, task, trials=trials, noise=noise, pad=pad, max_steps=max_steps,
                              workers=workers, video_dir=runs / "videos" / cell.name if video else None,
                              device=device)
            curve = ([_strict(asdict(point)) for point in read_curve(curve_paths(checkpoint)[0])]
                     if check else None)
            result.update(protocol=protocol, cell=cell.__dict__, recipe=chosen.name, train_overrides=settings[cell.name],
                          train=_strict(metrics),
                          encoders=pretraining if cell.init == "vital" else None, command=command,
                          curve=curve, curve_protocol=check.protocol() if check else None,
                          checkpoint_rule=check.keep if check else "validation",
                          # this run's wall clock: a training resumed from its resume file counts only its rest
                          seconds={"train": round(trained - started, 1), "evaluate": round(time.monotonic() - trained, 1),
                                   "resumed": resumed})
            _record(store_path, cell.name, result)
            write_report(task, profile, docs, command, runs, recipe)
    write_report(task, profile, docs, command, runs, recipe)
    stored = load_store(store_path)["cells"]
    return {cell.name: stored[cell.name] for cell in grid}


def _set_aside_other_run(checkpoint: Path, config, log, always: bool = False) -> None:
    """Before a recorded cell trains again with other overrides, the files of its run with the old
    ones go to <runs>/superseded/<cell>/ (kept, not lost): its resume state would refuse the new
    configuration and its curve would mix with the new run's. A half-done run of the new overrides
    (a retraining interrupted) is left to resume, unless ``always`` (a cell trained again for the
    checkpoint rule: a run of the same configuration, finished, would only resume)."""
    import torch

    made = None
    for path in (resume_path(checkpoint), checkpoint):
        if path.is_file():
            try:
                made = torch.load(path, map_location="cpu", weights_only=True)["config"]
            except Exception:  # noqa: BLE001 - unreadable: not a run to resume either
                made = ""
            break
    if made is None or (not always and made and resumable(made) == resumable(to_json(config))):
        return
    aside = checkpoint.parent / "superseded" / checkpoint.stem
    shutil.rmtree(aside, ignore_errors=True)
    aside.mkdir(parents=True)
    for path in run_files(checkpoint):
        path.rename(aside / path.name)
    log(f"{checkpoint.stem}: the run of its recorded overrides moved to {aside}")


def _strict(record: dict) -> dict:
    """``record`` with NaN (no validation set) as None, so that the JSON store stays strict JSON."""
    return {k: None if isinstance(v, float) and math.isnan(v) else v for k, v in record.items()}


def _pretrained(folder: Path, profile: str, overrides: list[str] | None, encoders: Path, cache_dir, log,
                device: str = "auto") -> dict:
    """The scalar metrics of the encoders at ``encoders``, pretraining them first unless finished."""
    config = pretrain_config(profile, overrides)
    metrics_path = encoders.parent / "metrics.json"
    metrics = json.loads(metrics_path.read_text()) if encoders.is_file() and metrics_path.is_file() else {}
    if metrics.get("steps") == config.steps:
        log(f"encoders: {encoders} (finished)")
    else:
        metrics = pretrain(folder, config, encoders, cache_dir=cache_dir, log=log, device=device)
    return {k: v for k, v in metrics.items() if isinstance(v, (int, float, str))}


def _outcome(pretraining: dict) -> dict:
    """What pretraining gave, without its throughput, which is the machine's."""
    return {k: v for k, v in pretraining.items() if k != "images_per_second"}


def load_store(path: Path) -> dict:
    """{"pretraining": scalar metrics of the encoders the latest VITaL cell used, "cells": {cell name: record}}."""
    path = Path(path)
    if not path.is_file():
        return {"pretraining": {}, "cells": {}}
    try:
        store = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"{path}: not a grid record ({error})") from None
    if not isinstance(store, dict) or set(store) != {"pretraining", "cells"}:
        raise ValueError(f"{path}: not a grid record (expected the keys 'pretraining' and 'cells')")
    return store


def _record(path: Path, cell: str, result: dict) -> None:
    """Add one evaluated cell to the record, read afresh (another grid run may have added cells)."""
    store = load_store(path)
    store["cells"][cell] = result
    if result["encoders"]:
        store["pretraining"] = result["encoders"]
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_suffix(".json.partial")
    partial.write_text(json.dumps(store, indent=1) + "\n")
    partial.replace(path)  # a run killed mid-write leaves the last complete record


def load_results(docs: Path, task: str, profile: str, recipe: str = DEFAULT_GRID_RECIPE) -> dict[str, dict]:
    return load_store(Path(docs) / f"{grid_recipe(recipe).files(task, profile)}.json")["cells"]


def cell_overrides(recipe: GridRecipe, task: str, policy: str, extra: list[str] | None = None) -> list[str]:
    """The overrides a cell of ``policy`` trains with: the recipe's for the task, then ``extra``."""
    return overrides_for(policy, [*recipe.train_overrides(task), *(extra or [])])


def trained_as_recipe(record: dict, recipe: GridRecipe, task: str) -> bool:
    """Whether a cell's record was trained with the overrides ``recipe`` gives its policy now (and
    perhaps `--train-set` ones after them) and kept the checkpoint its rule keeps; the report shows
    one that was not, but neither charts nor judges it."""
    return overrides_as_recipe(record, recipe, task) and kept_as_recipe(record, recipe)


def overrides_as_recipe(record: dict, recipe: GridRecipe, task: str) -> bool:
    """Whether a cell's record was trained with the overrides ``recipe`` gives its policy now (and
    perhaps `--train-set` ones after them)."""
    now = cell_overrides(recipe, task, record["cell"]["policy"])
    return record.get("train_overrides", [None])[:len(now)] == now


def _rule_of(record: dict) -> str:
    """How a cell's record chose its checkpoint (records before session 29 do not say: the best check)."""
    rule = record.get("checkpoint_rule") or ("best" if record.get("curve") else "validation")
    return {"best": "the best rollout check", "last": "the last step", "validation": "the lowest validation loss"}[rule]


def _rule_step(record: dict, recipe: GridRecipe) -> int | None:
    """The step whose checkpoint ``recipe``'s rule keeps on the record's curve (None: no curve)."""
    kept = kept_point([CurvePoint(**point) for point in record.get("curve") or []], recipe.keep)
    return kept.step if kept else None


def kept_as_recipe(record: dict, recipe: GridRecipe) -> bool:
    """Whether the checkpoint a cell's record evaluated is the one ``recipe``'s rule keeps on its
    curve: a cell kept by another rule still counts when both rules keep the same step (and one
    trained without checks, kept by validation loss, is not judged here)."""
    rule_step = _rule_step(record, recipe)
    return rule_step is None or record.get("train", {}).get("best_step") == rule_step


def overrides_for(policy: str, overrides: list[str] | None) -> list[str]:
    """The ``key=value`` overrides for every policy plus the ``<policy>:key=value`` ones for this one."""
    chosen = []
    for item in overrides or []:
        prefix, colon, rest = item.partition(":")
        if not colon:
            chosen.append(item)
        elif prefix not in POLICIES:
            raise ValueError(f"override {item!r}: the prefix must be one of {', '.join(POLICIES)}")
        elif prefix == policy:
            chosen.append(rest)
    return chosen


# --- the report ----------------------------------------------------------------------------------

def _percent(x: float | None) -> str:
    return "n/a" if x is None else f"{100 * x:.0f}%"


def _measured(result: dict | None) -> str:
    if result is None:
        return "not run"
    low, high = result["wilson_95"]
    return f"{100 * result['success_rate']:.0f}% [{100 * low:.0f}, {100 * high:.0f}]"


def report_table(task: str, results: dict[str, dict], marked: frozenset = frozenset()) -> str:
    """The grid beside the paper's numbers; a cell named in ``marked`` gets a dagger."""
    paper = PAPER.get(task, {})
    lines = ["| policy | modality | random (measured) | VITaL (measured) | paper random | paper VITaL | "
             "strain random | strain VITaL | strain change (paper) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for policy, modality in ORDER:
        names = [Cell(policy, modality, i).name for i in INITS]
        random, vital = (results.get(name) for name in names)
        if random is None and vital is None:
            continue
        measured = [_measured(r) + (" †" if name in marked else "") for name, r in zip(names, (random, vital))]
        expected = paper.get((policy, modality))
        strains = [r["strain_median"] if r else None for r in (random, vital)]
        change = (signed_percent(strains[1] / strains[0] - 1) if None not in strains and strains[0] > 0 else "n/a")
        paper_change = PAPER_STRAIN_CHANGE.get(task, {}).get((policy, modality))
        lines.append(f"| {policy} | {modality} | {measured[0]} | {measured[1]} | "
                     f"{_percent(expected[0]) if expected else 'n/a'} | {_percent(expected[1]) if expected else 'n/a'} | "
                     + " | ".join("n/a" if s is None else f"{s:.3f}" for s in strains)
                     + f" | {change} ({'n/a' if paper_change is None else signed_percent(paper_change)}) |")
    return "\n".join(lines)


def bar_chart(task: str, results: dict[str, dict], path: Path) -> None:
    """Success per (policy, modality): random solid, VITaL hatched (as the paper's figure), Wilson
    95% intervals as error bars, the paper's values as red ticks."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.patches import Patch

    groups = [(p, m) for p, m in ORDER if any(Cell(p, m, i).name in results for i in INITS)]
    fig, ax = plt.subplots(figsize=(1.5 * max(len(groups), 2) + 2.5, 3.8))
    width = 0.38
    for g, (policy, modality) in enumerate(groups):
        expected = PAPER.get(task, {}).get((policy, modality))
        for k, init in enumerate(INITS):
            x = g + (k - 0.5) * width
            result = results.get(Cell(policy, modality, init).name)
            if result is not None:
                rate, (low, high) = result["success_rate"], result["wilson_95"]
                ax.bar(x, rate, width, color="tab:blue" if policy == "act" else "tab:orange",
                       hatch="//" if init == "vital" else None, edgecolor="black", linewidth=0.6)
                ax.errorbar(x, rate, yerr=[[rate - low], [high - rate]], color="black", capsize=3, linewidth=0.8)
            if expected is not None:
                ax.plot([x - 0.3 * width, x + 0.3 * width], [expected[k]] * 2, color="red", linewidth=2.5)
    ax.set_xticks(np.arange(len(groups)), [f"{'ACT' if p == 'act' else 'DP'}\n{m}" for p, m in groups])
    ax.set_xlim(-0.6, len(groups) - 0.4)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate")
    ax.set_title(f"{task}: measured in simulation (bars, Wilson 95%) vs the paper (red)", fontsize=9)
    ax.legend(handles=[Patch(facecolor="white", edgecolor="black", label="random encoders"),
                       Patch(facecolor="white", edgecolor="black", hatch="//", label="VITaL-pretrained"),
                       plt.Line2D([], [], color="red", linewidth=2.5, label="paper (real robot)")],
              fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _resumed(seconds: dict) -> str:
    return "; resumed from a saved state, the time before not counted" if seconds.get("resumed") else ""


def _minutes(seconds: float) -> str:
    whole = round(seconds)
    return f"{whole // 60} min {whole % 60} s"


def write_report(task: str, profile: str, docs: Path, command: str = "", runs: Path | None = None,
                 recipe: str = DEFAULT_GRID_RECIPE) -> Path:
    """docs/<name>.md and .png from the evaluated cells in docs/<name>.json, <name> being
    <task>_<profile> or, for a recipe other than ``profile``, <task>_<profile>_<recipe>."""
    docs = Path(docs)
    chosen = grid_recipe(recipe)
    name = chosen.files(task, profile)
    store = load_store(docs / f"{name}.json")
    results, pretraining = store["cells"], store["pretraining"]
    stale = frozenset(n for n, r in results.items() if not trained_as_recipe(r, chosen, task))
    current = {n: r for n, r in results.items() if n not in stale}
    docs.mkdir(parents=True, exist_ok=True)
    bar_chart(task, current, docs / f"{name}.png")
    any_result = next(iter(results.values()), {})
    protocol = any_result.get("protocol", {})
    text = [f"# {task}, {profile} profile, recipe {recipe}: the paper's grid in simulation", "",
            "Written by `vital reproduce`; every figure below is measured by it (none is typed in).", "",
            f"Recipe {chosen.describe(task)} (`--recipe {recipe}`, vital/eval/grid_recipes.py).", ""]
    # the runs that evaluated these cells: a grid resumed with other cell choices has several
    commands = sorted({r["command"] for r in results.values() if r.get("command")})
    if not commands and command:
        commands = [command]
    if commands:
        text += ["```", *commands, "```", ""]
    if pretraining:
        text += [f"Pretraining: retrieval top-1 {pretraining.get('retrieval_top1_before', float('nan')):.3f} before, "
                 f"{pretraining.get('retrieval_top1_after', float('nan')):.3f} after "
                 f"(chance {pretraining.get('chance', float('nan')):.3f}), {pretraining.get('steps')} steps, "
                 f"{pretraining.get('train_episodes')} train / {pretraining.get('val_episodes')} validation demos.", ""]
    if protocol:
        text += [f"Evaluation: {protocol['trials']} trials per cell (seeds from {any_result.get('first_seed')}), "
                 f"goal noise {1000 * protocol['noise']:.1f} mm, {protocol['pad']} gel pad, at most "
                 f"{protocol['max_steps']} steps. Success: measured rate [Wilson 95% interval]. Strain: median over "
                 "trials of the mean |tangential strain| per step (px); the paper's change from pretraining in "
                 "brackets.", ""]
    text += [report_table(task, results, stale), ""]
    if stale:
        text += ["† trained with other overrides than the recipe gives now, or kept another checkpoint than its "
                 "rule keeps (under Cells): left out of the chart and the claims until `vital reproduce` trains "
                 "it again.", ""]
    text += [f"![success rates]({name}.png)", "",
             "## The paper's claims, checked", "",
             "Success compared by Fisher's exact test, strain by the Mann-Whitney U test on the per-trial "
             "strains (both two-sided), the task's p-values corrected together by Holm's method (the uncorrected "
             "beside); reproduced = the paper's direction with corrected p < 0.05 (`vital/eval/claims.py`, "
             "docs/results/judgement.md).", "",
             claims_table(task, current), "", "## Cells", ""]
    for cell_name, r in sorted(results.items()):
        reasons = ", ".join(f"{k}: {v}" for k, v in r["failure_reasons"].items()) or "none"
        train = r.get("train", {})
        reached = ", ".join(f"{k} {v}/{r['trials']}" for k, v in r.get("milestones", {}).items()) or "not recorded"
        encoders = r.get("encoders")
        text.append(f"- `{cell_name}`: {r['success_rate'] * r['trials']:.0f}/{r['trials']}, mean length "
                    f"{r['mean_episode_length']:.0f} steps, failures: {reasons}; trials that reached: {reached}; "
                    f"kept checkpoint: step {train.get('best_step')} ({_rule_of(r)}; "
                    f"validation loss {train.get('best_val_loss', float('nan')):.4f})"
                    + (f"; encoders' retrieval top-1 {encoders['retrieval_top1_after']:.3f}" if encoders else "")
                    + (f"; wall clock: training {_minutes(r['seconds']['train'])} (loading and rollout checks "
                       f"included{_resumed(r['seconds'])}), evaluation {_minutes(r['seconds']['evaluate'])}"
                       if r.get("seconds") else "")
                    + (f"; trained with the overrides {r.get('train_overrides', 'not recorded')}, not the "
                       f"recipe's now †" if not overrides_as_recipe(r, chosen, task) else "")
                    + (f"; the recipe's rule ({chosen.keep}) keeps step {_rule_step(r, chosen)} of its curve, "
                       f"not the step kept †" if not kept_as_recipe(r, chosen) else ""))
    timed = [r["seconds"] for r in results.values() if r.get("seconds") and not r["seconds"].get("resumed")]
    if timed:
        text += ["", f"Wall clock of the {len(timed)} timed cells (of {len(results)}), on the machine that ran them: "
                 f"training {_minutes(sum(t['train'] for t in timed))}, evaluation "
                 f"{_minutes(sum(t['evaluate'] for t in timed))}; demos and pretraining not included."]
    runs = runs or default_runs(task, profile, recipe)
    text += ["", f"Videos of each cell's first trial (six cameras and the GelSight preview): `{runs}/videos/` "
             "(not committed; `vital eval --policy <cell>.pt --video DIR --video-seeds S` films any trial)."]
    path = docs / f"{name}.md"
    path.write_text("\n".join(text) + "\n")
    return path
