"""Learning curves from rollouts: the best point by success on hand-made curve records, the CSV
across resumed runs, the figure, the protocol's checks; then a real tiny curve (2 evaluations of
2 trials) from a trained policy, consistent with `vital eval` on the same checkpoint."""

import json
import math

import pytest
import torch

import vital.eval.evaluate
from vital.cli import main
from vital.eval.curves import (CurvePoint, RolloutCheck, append_point, best_point, curve_from_checkpoints, kept_point,
                               plot_curve, read_curve, rollout_point)
from vital.training.run_files import curve_paths, run_snapshots, snapshot_path
from vital.eval.evaluate import Trial, evaluate, summarize, wilson_interval

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def point(step, successes, trials=4, val_loss=0.5, stages=None, checkpoint=None):
    low, high = wilson_interval(successes, trials)
    return CurvePoint(step, trials, successes, successes / trials, low, high,
                      stages if stages is not None else {"lifted": trials, "at_port": successes + 1,
                                                         "plugged": successes},
                      val_loss, 123.25, checkpoint or f"runs/act.step{step:07d}.pt")


def same(a: CurvePoint, b: CurvePoint) -> bool:
    """Field by field, with nan equal to nan (a validation-free run's loss)."""
    return all(x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y))
               for x, y in zip(vars(a).values(), vars(b).values())) and vars(a).keys() == vars(b).keys()


def test_the_kept_point_by_rule_best_or_last():
    points = [point(100, 3), point(300, 1), point(200, 2)]
    assert kept_point(points, "best").step == 100 and kept_point(points).step == 100
    assert kept_point(points, "last").step == 300  # the last step's, whatever its success
    assert kept_point([], "last") is None
    with pytest.raises(ValueError, match="checkpoint rule 'newest': must be one of best, last"):
        kept_point(points, "newest")
    with pytest.raises(ValueError, match="RolloutCheck.keep must be one of best, last, got 'newest'"):
        RolloutCheck("usb_plug", every=10, keep="newest")


def test_best_point_is_the_highest_success_and_the_later_step_on_a_tie():
    assert best_point([]) is None
    points = [point(100, 1), point(200, 3), point(300, 2), point(400, 3), point(500, 0)]
    assert best_point(points).step == 400  # 3/4 at 200 and 400: the later
    assert best_point(reversed(points)).step == 400  # whatever the order given
    assert best_point([point(100, 2), point(200, 1)]).step == 100  # not simply the last
    assert best_point([point(700, 0)]).step == 700
    # a rate, not a count: 3/4 beats 4/8
    assert best_point([point(100, 3, trials=4), point(200, 4, trials=8)]).step == 100


def test_csv_round_trip_across_a_resumed_run(tmp_path):
    csv_path = tmp_path / "runs" / "act.curve.csv"
    assert read_curve(csv_path) == []
    first = [point(100, 0, val_loss=float("nan")), point(200, 2, val_loss=0.0123456789012345)]
    for p in first:
        append_point(csv_path, p)
    back = read_curve(csv_path)
    assert len(back) == 2 and all(same(a, b) for a, b in zip(back, first))
    assert math.isnan(back[0].val_loss) and back[1].val_loss == 0.0123456789012345
    assert back[0].stages == {"lifted": 4, "at_port": 1, "plugged": 0}

    # "resume": a new process appends; a re-evaluated step replaces its row, a new stage gets a column
    again = point(200, 3, val_loss=0.01)
    later = point(300, 4, stages={"lifted": 4, "at_port": 4, "plugged": 4, "seated": 2})
    append_point(csv_path, later)
    append_point(csv_path, again)
    lines = csv_path.read_text().splitlines()
    assert lines[0] == ("step,trials,successes,success_rate,wilson_low,wilson_high,val_loss,mean_length,checkpoint,"
                        "stage_lifted,stage_at_port,stage_plugged,stage_seated")
    assert len(lines) == 4 and [line.split(",")[0] for line in lines[1:]] == ["100", "200", "300"]
    back = read_curve(csv_path)
    assert all(same(a, b) for a, b in zip(back, [first[0], again, later]))
    assert back[0].stages == {"lifted": 4, "at_port": 1, "plugged": 0}  # no "seated" where it was not measured
    assert best_point(back).step == 300
    assert not list(tmp_path.rglob("*.partial"))  # written atomically, nothing left behind

    (tmp_path / "other.csv").write_text("step,train_loss,val_loss,lr,seconds\n3,1.0,1.0,0.1,2.0\n")
    with pytest.raises(ValueError, match="other.csv: not a curve CSV"):
        read_curve(tmp_path / "other.csv")


def test_plot_writes_a_png(tmp_path):
    points = [point(100, 0, val_loss=0.4), point(200, 2, val_loss=float("nan")), point(300, 1, val_loss=0.2)]
    plot_curve(points, tmp_path / "curve.png", title="usb_plug: act visuotactile")
    plot_curve([], tmp_path / "empty.png")
    plot_curve([point(5, 1, val_loss=float("nan"))], tmp_path / "one.png")
    for name in ("curve", "empty", "one"):
        data = (tmp_path / f"{name}.png").read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 5000


@pytest.mark.parametrize("field, value", [("every", 0), ("trials", 0), ("noise", -0.001), ("noise", float("nan")),
                                          ("pad", "spare"), ("first_seed", -1), ("max_steps", 0), ("workers", 0),
                                          ("every", 2.5), ("task", "peg_in_hole")])
def test_rollout_check_names_the_bad_field(field, value):
    with pytest.raises(ValueError, match=rf"RolloutCheck\.{field}"):
        RolloutCheck(**{"task": "usb_plug", "every": 10, field: value})


def test_rollout_check_defaults_are_the_papers_protocol_on_seeds_of_their_own():
    check = RolloutCheck("usb_plug", every=50)
    assert (check.trials, check.noise, check.pad, check.max_steps, check.workers) == (20, 0.0025, "test", 300, 2)
    assert check.first_seed == 5000  # demos use 0.., `vital eval` 1000..


def _summary(successes, trials=2):
    stage = lambda ok: {"lifted": True, "at_port": ok, "plugged": ok}  # noqa: E731
    return summarize([Trial(5000 + i, i < successes, False, "plugged in" if i < successes else "step limit",
                            40 + i, 0.1, milestones=stage(i < successes)) for i in range(trials)])


def test_recording_a_rollout_keeps_the_best_and_passes_the_device_only_where_taken(tmp_path, monkeypatch):
    outcomes, calls = iter([1, 2, 2, 1, 0]), []

    def fake_evaluate(policy_path, task, trials, noise, pad, first_seed, workers, max_steps):
        calls.append((str(policy_path), task, trials, noise, pad, first_seed, workers, max_steps))
        return _summary(next(outcomes), trials)

    monkeypatch.setattr(vital.eval.curves, "evaluate", fake_evaluate)
    check, out = RolloutCheck("usb_plug", every=10, trials=2, workers=1), tmp_path / "act.pt"
    with pytest.warns(UserWarning, match="takes no device: curve rollouts run on the CPU"):
        kept = [check.record(out, snapshot_path(out, s), s, 0.1, device="cuda", log=lambda *a: None)[1]
                for s in (10, 20, 30, 40)]
    assert [b.step for b in kept] == [10, 20, 30, 30]  # 1/2, 2/2, 2/2 (a tie: the later), then 1/2
    assert kept[-1].checkpoint == str(snapshot_path(out, 30))
    # a resumed run evaluates step 30 again and does worse: the best goes back to step 20's snapshot
    point, best = check.record(out, snapshot_path(out, 30), 30, 0.1, log=lambda *a: None)
    assert point.successes == 0 and best.checkpoint == str(snapshot_path(out, 20))
    assert calls[0] == (str(tmp_path / "act.step0000010.pt"), "usb_plug", 2, 0.0025, "test", 5000, 1, 300)
    csv_path, png_path = curve_paths(out)
    assert csv_path.name == "act.curve.csv" and png_path.read_bytes().startswith(PNG_MAGIC)
    points = read_curve(csv_path)
    assert [p.successes for p in points] == [1, 2, 0, 1] and best_point(points).step == 20
    assert points[0].stages == {"lifted": 2, "at_port": 1, "plugged": 1} and points[0].mean_length == 40.5

    seen = {}

    def evaluate_on(policy_path, task, device="cpu", **kwargs):
        seen["device"] = device
        return _summary(0, kwargs["trials"])

    monkeypatch.setattr(vital.eval.curves, "evaluate", evaluate_on)
    rollout_point(check, out, 50, 0.1, device="cuda:0")
    assert seen["device"] == "cuda:0"


def test_recording_with_the_last_rule_keeps_each_new_step(tmp_path, monkeypatch):
    outcomes = iter([2, 1, 0])
    monkeypatch.setattr(vital.eval.curves, "evaluate", lambda path, task, **kwargs: _summary(next(outcomes)))
    check, out = RolloutCheck("usb_plug", every=10, trials=2, workers=1, keep="last"), tmp_path / "dp.pt"
    kept = [check.record(out, snapshot_path(out, s), s, 0.1, log=lambda *a: None)[1] for s in (10, 20, 30)]
    assert [k.step for k in kept] == [10, 20, 30]  # 2/2, 1/2, 0/2: the last step each time, not the best
    assert kept[-1].checkpoint == str(snapshot_path(out, 30))
    assert best_point(read_curve(curve_paths(out)[0])).step == 10


def test_snapshots_of_a_run_in_step_order(tmp_path):
    out = tmp_path / "act_vt.pt"
    for step in (300, 20, 1000):
        snapshot_path(out, step).write_bytes(b"")
    (tmp_path / "act_vt.stepX.pt").write_bytes(b"")
    out.write_bytes(b"")
    assert [p.name for p in run_snapshots(out)] == ["act_vt.step0000020.pt", "act_vt.step0000300.pt",
                                                   "act_vt.step0001000.pt"]


# --- a real tiny run -------------------------------------------------------------------------------

def test_a_rollout_point_is_what_vital_eval_measures(tiny_act):
    check = RolloutCheck("usb_plug", every=3, trials=2, max_steps=20, workers=1)
    p = rollout_point(check, tiny_act, step=3, val_loss=0.25)
    direct = evaluate(tiny_act, "usb_plug", trials=2, noise=0.0025, pad="test", first_seed=5000, workers=1,
                      max_steps=20)
    assert [t["seed"] for t in direct["per_trial"]] == [5000, 5001]
    assert (p.step, p.trials, p.val_loss, p.checkpoint) == (3, 2, 0.25, str(tiny_act))
    assert p.successes == sum(t["success"] for t in direct["per_trial"])
    assert p.success_rate == direct["success_rate"] and [p.wilson_low, p.wilson_high] == direct["wilson_95"]
    assert p.stages == direct["milestones"] and set(p.stages) == {"lifted", "at_port", "plugged"}
    assert p.mean_length == direct["mean_episode_length"] <= 20
    # deployment settings reach the rollouts (`vital curve --set`), and a curve's record names them
    smooth = RolloutCheck("usb_plug", every=3, trials=1, max_steps=5, workers=1, overrides=("ensemble_k=0.01",))
    assert rollout_point(smooth, tiny_act, step=3, val_loss=0.25).trials == 1
    assert smooth.protocol()["overrides"] == ["ensemble_k=0.01"] and "overrides" not in check.protocol()
    with pytest.raises(ValueError, match="hidden_dim cannot change on a trained act policy"):
        rollout_point(RolloutCheck("usb_plug", every=3, trials=1, workers=1, overrides=("hidden_dim=8",)),
                      tiny_act, step=3, val_loss=0.25)


def test_tiny_curve_over_saved_checkpoints_resumes_and_keeps_the_later_tie(tiny_act, tmp_path, monkeypatch):
    # two evaluation steps of one run: the snapshot at step 3 and the same weights saved as step 6
    out = tmp_path / "act.pt"
    blob = torch.load(tiny_act, weights_only=True)
    metrics = json.loads(blob["metrics"])
    assert metrics["last_step"] == 3
    torch.save(blob, snapshot_path(out, 3))
    torch.save({**blob, "metrics": json.dumps({**metrics, "last_step": 6, "val_loss": 0.125})}, snapshot_path(out, 6))

    check = RolloutCheck("usb_plug", every=3, trials=2, max_steps=8, workers=1)
    csv_path, png_path = curve_paths(out)
    lines = []
    points = curve_from_checkpoints(check, run_snapshots(out), csv_path, log=lines.append)
    assert [p.step for p in points] == [3, 6] and all(p.trials == 2 for p in points)
    assert points[0].val_loss == metrics["val_loss"] and points[1].val_loss == 0.125
    assert points[0].checkpoint == str(snapshot_path(out, 3))
    # the same weights on the same seeds: the same outcome, so the tie goes to the later step
    assert (points[0].successes, points[0].stages) == (points[1].successes, points[1].stages)
    assert best_point(points).step == 6
    assert png_path.read_bytes().startswith(PNG_MAGIC)
    assert len(lines) == 2

    # run again (through the subcommand): every step is in the CSV, nothing is rolled out
    monkeypatch.setattr(vital.eval.curves, "evaluate", lambda *a, **k: pytest.fail("re-evaluated a finished step"))
    assert main(["curve", "--task", "usb_plug", "--run", str(out), "--trials", "2", "--max-steps", "8",
                 "--workers", "1"]) == 0
    assert all(same(a, b) for a, b in zip(read_curve(csv_path), points))
