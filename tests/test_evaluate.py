"""`vital eval`: the metrics on hand-made trial records, seeded rollouts that repeat exactly
whether they run in one process or in workers, and videos of chosen trials that leave them unchanged."""

import imageio.v2 as imageio
import numpy as np
import pytest
import torch

from vital.eval.evaluate import Trial, evaluate, run_trial, summarize, tangential_strain, wilson_interval


def test_wilson_interval_known_values():
    assert wilson_interval(17, 20) == pytest.approx((0.6396, 0.9476), abs=1e-4)
    assert wilson_interval(0, 20) == pytest.approx((0.0, 0.1611), abs=1e-4)
    assert wilson_interval(20, 20) == pytest.approx((0.8389, 1.0), abs=1e-4)


def test_summary_of_hand_made_trials():
    stages = lambda *v: dict(zip(("lifted", "at_port", "plugged"), v))  # noqa: E731
    trials = [Trial(1, True, False, "plugged in", 150, 0.2, milestones=stages(True, True, True),
                    milestone_steps={"lifted": 40, "at_port": 100, "plugged": 150}),
              Trial(2, False, True, "dropped plug (away)", 90, 0.5, milestones=stages(True, False, False),
                    milestone_steps={"lifted": 50}),
              Trial(3, False, False, "step limit", 300, 0.1, milestones=stages(False, False, False),
                    milestone_steps={}),
              Trial(4, True, False, "plugged in", 170, 0.4, milestones=stages(True, True, True),
                    milestone_steps={"lifted": 60, "at_port": 120, "plugged": 170})]
    summary = summarize(trials)
    assert summary["milestones"] == {"lifted": 3, "at_port": 2, "plugged": 2}
    assert summary["milestone_mean_step"] == {"lifted": 50.0, "at_port": 110.0, "plugged": 160.0}
    assert summary["success_rate"] == 0.5 and summary["trials"] == 4
    assert summary["failure_reasons"] == {"dropped plug (away)": 1, "step limit": 1}
    assert summary["mean_episode_length"] == 177.5
    assert summary["strain_median"] == pytest.approx(0.3)
    assert summary["wilson_95"] == pytest.approx(list(wilson_interval(2, 4)))


def test_tangential_strain_is_the_mean_magnitude():
    tactile = np.zeros((2, 2, 3), np.float32)
    tactile[0, 0, 1:] = (3.0, 4.0)
    assert tangential_strain(tactile) == pytest.approx(5.0 / 4)


def test_seeded_trials_repeat_in_workers(tiny_act):
    """Same trials in one process or two; in-process trials give the caller its torch threads back
    (a training run's rollout checks must not leave it on one core)."""
    before = torch.get_num_threads()
    torch.set_num_threads(3)
    one = evaluate(tiny_act, "usb_plug", trials=2, workers=1, max_steps=8)
    threads_after = torch.get_num_threads()
    torch.set_num_threads(before)
    assert threads_after == 3
    two = evaluate(tiny_act, "usb_plug", trials=2, workers=2, max_steps=8)
    assert one["per_trial"] == two["per_trial"]
    assert [t["seed"] for t in one["per_trial"]] == [1000, 1001]
    assert all(t["steps"] == 8 and t["reason"] == "step limit" for t in one["per_trial"])
    assert all(set(t["milestone_steps"]) == {k for k, v in t["milestones"].items() if v} for t in one["per_trial"])
    assert one["pad"] == "test" and one["noise"] == 0.0025
    assert one["overrides"] == [] and one["deployment"] == {"ensembling": "newest", "ensemble_k": 0.25}


def test_deployment_settings_reach_every_trial_and_the_record(tiny_act):
    """`vital eval --set`: a trial runs the changed ensembling (the same seed's goals differ from the
    checkpoint's own once a second chunk is blended in), in workers too, and the record says what ran."""
    def goals(*overrides):
        seen = []
        run_trial(str(tiny_act), "usb_plug", 1000, noise=0.0, max_steps=6, overrides=overrides,
                  on_step=lambda lab, goal, info: seen.append(goal))
        return np.array(seen)

    own, smooth = goals(), goals("ensemble_k=0.01")
    np.testing.assert_array_equal(own[0], smooth[0])  # one chunk: nothing to blend
    assert not np.allclose(own[1:], smooth[1:])
    record = evaluate(tiny_act, "usb_plug", trials=2, workers=2, max_steps=4, overrides=("ensemble_k=0.01",))
    assert record["overrides"] == ["ensemble_k=0.01"]
    assert record["deployment"] == {"ensembling": "newest", "ensemble_k": 0.01}
    with pytest.raises(ValueError, match="hidden_dim cannot change on a trained act policy"):
        evaluate(tiny_act, "usb_plug", trials=1, overrides=("hidden_dim=8",))


def test_a_filmed_trial_has_a_frame_per_step_and_the_same_numbers(tiny_act, tmp_path):
    plain = evaluate(tiny_act, "usb_plug", trials=2, workers=1, max_steps=6)
    filmed = evaluate(tiny_act, "usb_plug", trials=2, workers=1, max_steps=6, video_dir=tmp_path, video_seeds=[1001])
    assert [t["video"] for t in filmed["per_trial"]] == [None, str(tmp_path / "usb_plug_seed1001.mp4")]
    assert [{**t, "video": None} for t in filmed["per_trial"]] == plain["per_trial"]
    with imageio.get_reader(filmed["per_trial"][1]["video"]) as video:
        frames = list(video.iter_data())
        assert video.get_meta_data()["fps"] == 10
    # six 240 x 320 cameras in 2 x 3, and a fourth column: the GelSight preview over the caption
    assert len(frames) == 6 and {f.shape for f in frames} == {(480, 1280, 3)}


def test_video_seeds_must_be_trial_seeds(tiny_act, tmp_path):
    with pytest.raises(ValueError, match=r"video seeds \[999\] are not among the trial seeds 1000..1001"):
        evaluate(tiny_act, "usb_plug", trials=2, video_dir=tmp_path, video_seeds=[999])
