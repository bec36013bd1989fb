"""`vital reproduce` end to end on a tiny grid: real bags, pretraining, training, evaluation in the
lab, the report; a second run skips every finished cell. The paper's claims judged on hand-made cells."""

import dataclasses
import json
import math

import pytest

from vital.eval.claims import CLAIMS, check, claims_table, judge
from vital.cli import main
from vital.eval.evaluate import Trial, summarize
from vital.eval.grid_recipes import STACKING_TASKS, grid_recipe
from vital.eval.reproduce import (Cell, cell_overrides, cells, kept_as_recipe, load_results, overrides_for,
                                  report_table, reproduce, trained_as_recipe, write_report)
from vital.io.collect import collect
from vital.training.train import make_config as train_config

TINY_PRETRAIN = ["steps=4", "val_every=4", "val_sets=2", "n_samples=5", "episodes_per_step=2", "dt_min=3",
                 "cameras=wrist,front", "image_size=32x48", "tactile_size=32x48", "threads=2"]
TINY_TRAIN = ["cameras=wrist,front", "image_size=32x48", "tactile_size=32x48", "steps=3", "val_every=3",
              "val_samples=4", "threads=2",
              "act:hidden_dim=32", "act:feedforward_dim=64", "act:encoder_layers=1", "act:decoder_layers=1",
              "act:heads=2", "act:horizon=8",
              "diffusion:down_dims=16,32", "diffusion:step_embed_dim=16", "diffusion:horizon=8",
              "diffusion:n_action_steps=4", "diffusion:warmup_steps=1"]


def test_tiny_grid_end_to_end_then_resumes(small_bags, tmp_path):
    grid = [Cell("act", "vision", "random"), Cell("act", "vision", "vital"), Cell("diffusion", "tactile", "vital")]
    runs, docs = tmp_path / "runs", tmp_path / "docs"
    kwargs = dict(bags=small_bags, docs=docs, episodes=3, trials=2, max_steps=4, workers=1,
                  pretrain_overrides=TINY_PRETRAIN, train_overrides=TINY_TRAIN, cache_dir=tmp_path / "cache",
                  command="vital reproduce --task usb_plug (tiny test grid)", eval_every=3, eval_trials=1)
    lines = []
    results = reproduce("usb_plug", "cpu", runs=runs, grid=grid, log=lines.append, **kwargs)

    assert set(results) == {c.name for c in grid}
    for result in results.values():  # one rollout check at the last step chose each cell's checkpoint
        assert [point["step"] for point in result["curve"]] == [3] and result["curve"][0]["trials"] == 1
        assert result["curve_protocol"]["first_seed"] == 5000 and result["train"]["best_step"] == 3
    stored = load_results(docs, "usb_plug", "cpu")  # the committed record the grid resumes from
    assert stored == results
    pretraining = json.loads((docs / "usb_plug_cpu.json").read_text())["pretraining"]
    assert pretraining["steps"] == 4 and 0 <= pretraining["retrieval_top1_after"] <= 1
    for cell in grid:
        result = stored[cell.name]
        assert result["trials"] == 2 and result["cell"] == {"policy": cell.policy, "modality": cell.modality,
                                                            "init": cell.init}
        assert result["kind"] == cell.policy and result["modality"] == cell.modality
        assert result["encoders"] == (pretraining if cell.init == "vital" else None)
        assert result["command"] == kwargs["command"]
        assert result["train_overrides"] == overrides_for(cell.policy, TINY_TRAIN)
        assert [t["seed"] for t in result["per_trial"]] == [1000, 1001]
        assert all(t["steps"] <= 4 for t in result["per_trial"])
        assert (runs / "videos" / cell.name / "usb_plug_seed1000.mp4").stat().st_size > 0
    report = (docs / "usb_plug_cpu.md").read_text()
    assert "vital reproduce --task usb_plug (tiny test grid)" in report
    assert report_table("usb_plug", stored) in report
    assert (docs / "usb_plug_cpu.png").stat().st_size > 1000
    assert "| act | vision |" in report and "| diffusion | tactile |" in report
    assert "| diffusion | vision |" not in report  # only cells that ran are reported
    assert "trials that reached: lifted" in report
    assert "Recipe profile: the profile's own settings" in report
    assert all(result["recipe"] == "profile" for result in results.values())
    assert all(result["seconds"]["train"] > 0 and result["seconds"]["evaluate"] > 0 for result in results.values())
    assert report.count("; wall clock: training ") == len(grid)
    assert f"Wall clock of the {len(grid)} timed cells (of {len(grid)})" in report

    # the finished encoders as another machine would have timed them: the same encoders (checked below)
    metrics_path = runs / "metrics.json"
    metrics = json.loads(metrics_path.read_text())
    metrics_path.write_text(json.dumps({**metrics, "images_per_second": metrics["images_per_second"] / 2}))

    # On another machine (no runs folder) the finished grid is skipped from the record alone:
    # no demos are looked at, nothing is pretrained or trained.
    stamps = {p.name: p.stat().st_mtime_ns for p in runs.iterdir() if p.is_file()}
    lines.clear()
    elsewhere = tmp_path / "other_machine_runs"
    assert reproduce("usb_plug", "cpu", runs=elsewhere, grid=grid, log=lines.append, **kwargs) == results
    assert sum("evaluated already" in line for line in lines) == len(grid) and len(lines) == len(grid)
    assert not elsewhere.exists()

    # A cell added later trains on the finished encoders; the others are not rerun.
    lines.clear()
    more = reproduce("usb_plug", "cpu", runs=runs, grid=[*grid, Cell("act", "tactile", "vital")],
                     log=lines.append, **kwargs)
    assert sum("evaluated already" in line for line in lines) == len(grid)
    assert any("(finished)" in line for line in lines)  # pretraining is not rerun
    assert not any("warning" in line for line in lines), lines
    assert {name: more[name] for name in results} == results and more["act_tactile_vital"]["trials"] == 2
    assert {p.name: p.stat().st_mtime_ns for p in runs.iterdir() if p.name in stamps} == stamps

    # Other overrides for one policy: its cell is trained again, saying why; the others are kept.
    lines.clear()
    changed = reproduce("usb_plug", "cpu", runs=runs, grid=grid, log=lines.append,
                        **{**kwargs, "train_overrides": [*TINY_TRAIN, "diffusion:n_action_steps=2"]})
    assert [line.split(":")[0] for line in lines if "trained again" in line] == ["diffusion_tactile_vital"]
    assert changed["diffusion_tactile_vital"]["train_overrides"][-1] == "n_action_steps=2"
    assert [point["step"] for point in changed["diffusion_tactile_vital"]["curve"]] == [3]  # its own curve alone
    aside = runs / "superseded" / "diffusion_tactile_vital"  # the earlier run, kept
    assert {p.name for p in aside.iterdir()} >= {"diffusion_tactile_vital.pt", "diffusion_tactile_vital.pt.resume.pt",
                                                "diffusion_tactile_vital.curve.csv"}
    assert {name: changed[name] for name in ("act_vision_random", "act_vision_vital")} == \
        {name: results[name] for name in ("act_vision_random", "act_vision_vital")}

    # A cell trained but not recorded (killed while evaluated) resumes its finished training: its record
    # says so, and the report counts none of its training time.
    store = json.loads((docs / "usb_plug_cpu.json").read_text())
    del store["cells"]["act_vision_random"]
    (docs / "usb_plug_cpu.json").write_text(json.dumps(store))
    again = reproduce("usb_plug", "cpu", runs=runs, grid=[Cell("act", "vision", "random")], log=lines.append, **kwargs)
    assert again["act_vision_random"]["seconds"]["resumed"] and not results["act_vision_random"]["seconds"]["resumed"]
    assert again["act_vision_random"]["success_rate"] == results["act_vision_random"]["success_rate"]
    report = (docs / "usb_plug_cpu.md").read_text()
    more = load_results(docs, "usb_plug", "cpu")
    assert report.count("resumed from a saved state") == 1 and f"{len(more) - 1} timed cells (of {len(more)})" in report
    stamps = {p.name: p.stat().st_mtime_ns for p in runs.iterdir() if p.is_file()}

    # --report-only rewrites the report from the record and runs nothing
    (docs / "usb_plug_cpu.md").unlink()
    assert main(["reproduce", "--task", "usb_plug", "--docs", str(docs), "--report-only"]) == 0
    assert report_table("usb_plug", more) in (docs / "usb_plug_cpu.md").read_text()
    assert {p.name: p.stat().st_mtime_ns for p in runs.iterdir() if p.name in stamps} == stamps


def test_a_file_that_is_not_a_grid_record_is_refused(tmp_path):
    for text in ('{"act_vision_random": {}}', '{"pretraining": {}, "cells": {"act_vi'):  # another format; cut short
        (tmp_path / "usb_plug_cpu.json").write_text(text)
        with pytest.raises(ValueError, match="usb_plug_cpu.json: not a grid record"):
            load_results(tmp_path, "usb_plug", "cpu")


def test_the_frozen_recipe_gives_every_cell_of_every_task_a_valid_config():
    """Issue 22's recipe: cached frozen features and its steps in every cell, keypoints from layer1 on
    the stacking tasks only, Diffusion Policy's relative goals and batch 32 likewise; its files are its own."""
    frozen, plain = grid_recipe("frozen"), grid_recipe("profile")
    for task in ("usb_plug", *STACKING_TASKS):
        stacking = task in STACKING_TASKS
        for cell in cells():
            config = train_config(cell.policy, "cpu", cell.modality, "encoders.pt" if cell.init == "vital" else None,
                                  overrides_for(cell.policy, frozen.train_overrides(task)))
            assert config.cache_features and config.val_every == 1000, (task, cell)
            if cell.policy == "act":
                assert (config.steps, config.lr, config.lr_schedule, config.warmup_steps) == (8000, 3e-4, "cosine", 500)
                assert (config.keypoints, config.keypoint_layer, config.ensemble_k) == \
                    ((32, 1, 0.01) if stacking else (0, 2, train_config("act", "cpu", cell.modality).ensemble_k))
            else:
                assert (config.steps, config.ema_decay, config.relative_actions) == \
                    (20000 if task == "cube_stack" else 10000, 0.999, stacking)
                assert (config.keypoints, config.keypoint_layer, config.batch_size) == \
                    ((32, 1, 32) if stacking else (0, 2, train_config("diffusion", "cpu", cell.modality).batch_size))
        assert plain.train_overrides(task) == [] and plain.files(task, "cpu") == f"{task}_cpu"
        assert frozen.files(task, "cpu") == f"{task}_cpu_frozen" and "dart_noise=0.0025" in frozen.describe(task)
    with pytest.raises(ValueError, match="unknown grid recipe 'fast'; valid: profile, frozen"):
        grid_recipe("fast")


def test_a_recipe_grid_on_demos_of_its_own_and_not_on_others(small_bags, tmp_path):
    """The frozen recipe refuses demos collected without its DART noise (naming the folder), writing
    nothing; on DART demos one cell runs with cached features into files of the recipe's names."""
    docs, kwargs = tmp_path / "docs", dict(episodes=3, trials=1, max_steps=4, workers=1, video=False, eval_trials=1,
                                           train_overrides=TINY_TRAIN, cache_dir=tmp_path / "cache")
    grid = [Cell("act", "vision", "random")]
    with pytest.raises(ValueError, match=r"usb_plug: demos collected with DART noise 0 m where 0.0025 m is asked for"):
        reproduce("usb_plug", "cpu", bags=small_bags, runs=tmp_path / "runs", docs=docs, grid=grid, recipe="frozen",
                  log=lambda *a: None, **kwargs)
    assert not docs.exists()

    bags = tmp_path / "dart"
    collect("usb_plug", 3, bags, height=48, width=64, dart_noise=0.0025, progress=False)
    lines = []
    results = reproduce("usb_plug", "cpu", bags=bags, runs=tmp_path / "runs", docs=docs, grid=grid, recipe="frozen",
                        eval_every=1, log=lines.append, **kwargs)
    record = results["act_vision_random"]
    assert record["recipe"] == "frozen"
    assert load_results(docs, "usb_plug", "cpu", "frozen") == results
    assert any("encoder features" in str(line) for line in lines)  # cache_features came from the recipe
    assert sorted(p.name for p in docs.iterdir()) == ["usb_plug_cpu_frozen.json", "usb_plug_cpu_frozen.md",
                                                      "usb_plug_cpu_frozen.png"]
    assert "Recipe frozen: issue 22's recipe" in (docs / "usb_plug_cpu_frozen.md").read_text()
    # the recipe keeps the last step's weights: checks at steps 1, 2, 3 only draw the curve
    assert [point["step"] for point in record["curve"]] == [1, 2, 3]
    assert (record["checkpoint_rule"], record["train"]["best_step"]) == ("last", 3)

    # a record that kept an earlier check (the rule before session 29) is trained again, its finished
    # run (the same configuration: it would only resume) set aside first
    store_path = docs / "usb_plug_cpu_frozen.json"
    store = json.loads(store_path.read_text())
    store["cells"]["act_vision_random"]["train"]["best_step"] = 1
    del store["cells"]["act_vision_random"]["checkpoint_rule"]
    store_path.write_text(json.dumps(store))
    report = write_report("usb_plug", "cpu", docs, recipe="frozen").read_text()
    assert "the recipe's rule (last) keeps step 3 of its curve, not the step kept †" in report
    assert "kept checkpoint: step 1 (the best rollout check;" in report
    lines.clear()
    again = reproduce("usb_plug", "cpu", bags=bags, runs=tmp_path / "runs", docs=docs, grid=grid, recipe="frozen",
                      eval_every=1, log=lines.append, **kwargs)["act_vision_random"]
    assert "act_vision_random: its record kept the checkpoint of step 1, the recipe's rule (last) keeps step 3: " \
           "trained again" in lines
    assert (tmp_path / "runs" / "superseded" / "act_vision_random" / "act_vision_random.pt.resume.pt").is_file()
    assert (again["checkpoint_rule"], again["train"]["best_step"]) == ("last", 3)
    assert not again["seconds"]["resumed"]
    assert "†" not in (docs / "usb_plug_cpu_frozen.md").read_text()


def test_a_cell_trained_with_other_overrides_than_its_recipes_is_marked_and_not_judged(tmp_path):
    """A rect_stack DP cell of the frozen recipe before its DP read keypoints stays in the report,
    marked, but out of the claims; one with the recipe's overrides and a `--train-set` after them counts."""
    frozen = grid_recipe("frozen")
    now = cell_overrides(frozen, "rect_stack", "diffusion")
    before = [item for item in now if not item.startswith(("keypoint", "batch_size"))]
    records = {}
    for init, successes, overrides in (("random", 0, before), ("vital", 15, [*now, "threads=1"])):
        cell = Cell("diffusion", "vision", init)
        records[cell.name] = {**cell_summary(successes, [0.1 + 0.01 * i for i in range(20)]), "cell": cell.__dict__,
                              "train_overrides": overrides}
    old, new = records["diffusion_vision_random"], records["diffusion_vision_vital"]
    assert not trained_as_recipe(old, frozen, "rect_stack") and trained_as_recipe(new, frozen, "rect_stack")
    assert not trained_as_recipe({"cell": old["cell"]}, frozen, "rect_stack")  # recorded before overrides were
    assert trained_as_recipe({"cell": old["cell"]}, grid_recipe("profile"), "rect_stack")  # the profile has none
    (tmp_path / "rect_stack_cpu_frozen.json").write_text(json.dumps({"pretraining": {}, "cells": records}))
    report = write_report("rect_stack", "cpu", tmp_path, recipe="frozen").read_text()
    assert "| diffusion | vision | 0% [0, 16] † | 75% [53, 89] |" in report
    assert "not run: diffusion_vision_random |" in report  # the claim waits for a cell of the recipe's
    assert report.count("not the recipe's now †") == 1 and "left out of the chart and the claims" in report


def test_a_cell_counts_for_a_rule_when_it_kept_the_step_that_rule_keeps():
    """Records of the frozen recipe's grids before it kept the last step (no ``checkpoint_rule``):
    one that kept its last check counts, one that kept an earlier, better check does not; without
    a curve (kept by validation loss) the rule does not apply."""
    frozen, profile = grid_recipe("frozen"), grid_recipe("profile")
    assert (frozen.keep, profile.keep) == ("last", "best") and "kept checkpoint: the last step" in frozen.describe("usb_plug")
    curve = [{"step": 5000, "trials": 10, "successes": 9, "success_rate": 0.9, "wilson_low": 0.6, "wilson_high": 0.98,
              "stages": {}, "val_loss": None, "mean_length": 200.0, "checkpoint": "a.step0005000.pt"},
             {"step": 10000, "trials": 10, "successes": 7, "success_rate": 0.7, "wilson_low": 0.4, "wilson_high": 0.89,
              "stages": {}, "val_loss": None, "mean_length": 220.0, "checkpoint": "a.step0010000.pt"}]
    cell = Cell("diffusion", "vision", "vital")
    base = {"cell": cell.__dict__, "train_overrides": cell_overrides(frozen, "rect_stack", "diffusion"), "curve": curve}
    early, last = ({**base, "train": {"best_step": step}} for step in (5000, 10000))
    assert not kept_as_recipe(early, frozen) and kept_as_recipe(early, profile)
    assert kept_as_recipe(last, frozen) and not kept_as_recipe(last, profile)
    assert not trained_as_recipe(early, frozen, "rect_stack") and trained_as_recipe(last, frozen, "rect_stack")
    assert kept_as_recipe({**early, "curve": None}, frozen)
    with pytest.raises(ValueError, match="keep must be one of best, last, got 'newest'"):
        dataclasses.replace(frozen, keep="newest")


def test_grid_order_and_override_prefixes():
    grid = cells()
    assert len(grid) == 12 and grid[:2] == [Cell("act", "vision", "random"), Cell("act", "vision", "vital")]
    assert [c.modality for c in grid[::4]] == ["vision", "visuotactile", "tactile"]
    assert overrides_for("act", ["steps=3", "act:hidden_dim=32", "diffusion:horizon=8"]) == ["steps=3", "hidden_dim=32"]
    with pytest.raises(ValueError, match="prefix must be one of"):
        overrides_for("act", ["dp:horizon=8"])
    with pytest.raises(ValueError, match="unknown modality touch"):
        cells(modalities=["touch"])


def cell_summary(successes: int, strains, lifted: int = 0, trials: int = 20) -> dict:
    """`vital eval`'s summary of hand-made trial records."""
    return summarize([Trial(1000 + i, i < successes, False, "plugged in" if i < successes else "step limit", 100,
                            float(strains[i]) if len(strains) > 1 else float(strains[0]),
                            milestones={"lifted": i < max(lifted, successes)}) for i in range(trials)])


def test_claims_are_judged_by_the_stated_rule_on_hand_made_cells():
    by_claim = {claim.text: claim for claim in CLAIMS["usb_plug"]}
    results = {
        "act_vision_random": cell_summary(2, [0.30] * 10 + [0.32] * 10),
        "act_vision_vital": cell_summary(15, [0.10] * 10 + [0.12] * 10),
        "diffusion_vision_random": cell_summary(9, [0.2], lifted=10),
        "diffusion_vision_vital": cell_summary(12, [0.2]),
        "act_visuotactile_random": cell_summary(18, [0.2]),
        "act_visuotactile_vital": cell_summary(10, [0.2]),
        "diffusion_tactile_random": cell_summary(0, [0.1]),
        "diffusion_tactile_vital": cell_summary(1, [0.1]),
    }
    verdict = lambda text: check(by_claim[text], results)  # noqa: E731
    act_vision = verdict("pretraining raises vision-only success (ACT)")
    assert act_vision["measured"] == "2/20 -> 15/20" and act_vision["p"] < 1e-3 and act_vision["verdict"] == "reproduced"
    dp_vision = verdict("pretraining raises vision-only success (DP)")
    assert dp_vision["verdict"] == "same direction, not significant"
    assert dp_vision["milestones"] == "lifted 10 -> 12 (p 0.75)"
    assert verdict("pretraining raises visuo-tactile success (ACT)")["verdict"] == "opposite direction, significant"
    # Fisher's exact test by hand for 18/20 vs 10/20: the tables at least as extreme, both tails
    tables = [(a, 28 - a) for a in range(8, 21) if 0 <= 28 - a <= 20]
    prob = {a: math.comb(20, a) * math.comb(20, b) / math.comb(40, 28) for a, b in tables}
    assert verdict("pretraining raises visuo-tactile success (ACT)")["p"] == pytest.approx(
        sum(p for p in prob.values() if p <= prob[18] * (1 + 1e-9)))
    strain = verdict("pretraining lowers the strain, vision-only (ACT)")
    assert strain["verdict"] == "reproduced" and strain["measured"] == "0.310 -> 0.110 px (-65%)" and strain["p"] < 1e-3
    assert verdict("pretraining lowers the strain, vision-only (DP)")["verdict"] == "no difference"
    without_trials = {**results, "act_vision_vital": {k: v for k, v in results["act_vision_vital"].items()
                                                      if k != "per_trial"}}
    assert check(by_claim["pretraining lowers the strain, vision-only (ACT)"], without_trials)["verdict"] == "not judged"
    assert verdict("tactile-only DP never succeeds") == {"measured": "0/20 and 1/20", "p": None, "verdict": "contradicted"}
    touch = verdict("touch raises success, random encoders (DP)")
    assert touch["verdict"] == "not run" and "diffusion_visuotactile_random" in touch["measured"]
    # a task's claims judged together: Holm's step-down correction, by hand (the i-th smallest of k
    # p-values times k - i, never below the one before, at most 1), and verdicts by the corrected p;
    # the comparisons not run yet stay in the family (k) as p = 1
    judged = {claim.text: outcome for claim, outcome in judge("usb_plug", results)}
    raw = sorted(o["p"] for o in judged.values() if o["p"] is not None)
    not_run = [text for text, o in judged.items() if o["verdict"] == "not run" and by_claim[text].kind != "no success"]
    expected, running = [], 0.0
    for i, p in enumerate(raw):
        running = max(running, min(1.0, (len(raw) + len(not_run) - i) * p))
        expected.append(running)
    assert len(raw) == 7 and len(not_run) == 4
    assert sorted(o["p_holm"] for o in judged.values() if "p_holm" in o) == pytest.approx(expected)
    complete = {claim.text: o for claim, o in judge("usb_plug", {**results, **{name: cell_summary(5, [0.2]) for name in (
        "act_tactile_random", "act_tactile_vital", "diffusion_visuotactile_random", "diffusion_visuotactile_vital")}})}
    assert not any(o["verdict"] == "not run" for o in complete.values())
    assert complete["pretraining raises vision-only success (ACT)"]["p_holm"] <= judged[
        "pretraining raises vision-only success (ACT)"]["p_holm"]  # the part-way grid never corrects less
    corrected = judged["pretraining raises visuo-tactile success (ACT)"]  # significant alone, not among seven
    assert corrected["p"] < 0.05 <= corrected["p_holm"] and corrected["verdict"] == "opposite direction"
    assert judged["pretraining raises vision-only success (ACT)"]["verdict"] == "reproduced"
    assert judged["tactile-only DP never succeeds"]["verdict"] == "contradicted" and "p_holm" not in judged[
        "tactile-only DP never succeeds"]
    table = claims_table("usb_plug", results)
    assert table.count("\n") == len(CLAIMS["usb_plug"]) + 1 and "| 2/20 -> 15/20 |" in table
    assert "| p (Holm) | p (uncorrected) |" in table and "| opposite direction |" in table
    assert claims_table("cube_stack", {}).count("| not run |") == len(CLAIMS["cube_stack"]) == 6
    # the paper's strain changes are usb_plug's; a block task's table shows none
    assert "| -65% (-20%) |" in report_table("usb_plug", results)
    assert "| -65% (n/a) |" in report_table("cube_stack", results)
    tiny_drop = report_table("cube_stack", {**results, "diffusion_tactile_vital": cell_summary(1, [0.0999])})
    assert "| +0% (n/a) |" in tiny_drop and "-0%" not in tiny_drop  # a change that rounds to 0 is not "-0%"


def test_demo_recipes_are_valid_and_the_state_one_runs_end_to_end(tmp_path, monkeypatch, capsys):
    """Every `vital demo` recipe's overrides build the configurations they name; the state recipe,
    shrunk to 2 demos, 2 steps and 1 trial, collects, trains and evaluates in the lab and writes its
    record, and says what it ran."""
    from vital.eval import demo
    from vital.models.pretraining.configuration_pretraining import make_config as pretrain_config
    from vital.training.train import make_config as train_config

    for recipe in demo.RECIPES.values():
        config = train_config("act", "cpu", recipe.modality, None, list(recipe.train))
        assert config.modality == recipe.modality and config.steps == 3000
        if recipe.encoders == "vital":
            assert pretrain_config("cpu", list(recipe.pretrain)).temperature == 0.1
    small = dataclasses.replace(demo.RECIPES["state"], train=demo.RECIPES["state"].train + (
        "steps=2", "val_every=2", "hidden_dim=32", "feedforward_dim=64", "encoder_layers=1", "decoder_layers=1",
        "heads=2", "horizon=8"))
    monkeypatch.setitem(demo.RECIPES, "small", small)
    results = demo.end_to_end(tmp_path, recipe="small", episodes=2, trials=1)
    record = json.loads((tmp_path / "cube_stack_act_state.json").read_text())
    assert record["trials"] == 1 and record["modality"] == "state" and "recipe 'state'" in record["recipe"]
    assert results["act_state"]["success_rate"] == record["success_rate"]
    assert sorted(p.name for p in (tmp_path / "bags" / "cube_stack").iterdir()) == ["episode_0000", "episode_0001"]
    printed = capsys.readouterr().out
    assert "privileged-state policy" in printed and "cube_stack, ACT state: " in printed


def test_compare_two_records_with_the_claims_tests(tmp_path, capsys):
    """`vital compare` on a `vital eval --json` file and a grid record's cell: Fisher's exact test on
    successes and each stage, Mann-Whitney U on strain (scipy's, two-sided); a missing cell is a
    one-line error naming the cells there are."""
    from scipy.stats import fisher_exact, mannwhitneyu

    def record(wins, lifted, strains):
        trials = [Trial(seed, seed < wins, False, "", 300, s, milestones={"lifted": seed < lifted})
                  for seed, s in enumerate(strains)]
        return summarize(trials) | {"per_trial": [dataclasses.asdict(t) for t in trials]}

    first, second = record(2, 11, [0.1 + 0.01 * i for i in range(20)]), record(9, 12, [0.2 + 0.02 * i for i in range(20)])
    (tmp_path / "first.json").write_text(json.dumps(first))
    (tmp_path / "grid.json").write_text(json.dumps({"pretraining": {}, "cells": {"act_vision_vital": second}}))
    assert main(["compare", str(tmp_path / "first.json"), f"{tmp_path / 'grid.json'}:act_vision_vital", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["success"][:4] == [2, 20, 9, 20]
    assert result["success"][4] == pytest.approx(fisher_exact([[2, 18], [9, 11]]).pvalue)
    assert result["stages"]["lifted"][2] == pytest.approx(fisher_exact([[11, 9], [12, 8]]).pvalue)
    assert result["strain"][2] == pytest.approx(mannwhitneyu([t["strain"] for t in first["per_trial"]],
                                                             [t["strain"] for t in second["per_trial"]]).pvalue)
    assert main(["compare", str(tmp_path / "first.json"), f"{tmp_path / 'grid.json'}:nope"]) == 2
    assert "has no cell 'nope' (cells: act_vision_vital)" in capsys.readouterr().err
