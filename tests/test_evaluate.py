"""`vital eval`: the metrics on hand-made trial records, and seeded rollouts that repeat exactly
whether they run in one process or in workers."""

import numpy as np
import pytest

from vital.evaluate import Trial, evaluate, summarize, tangential_strain, wilson_interval
from vital.train import make_config, train

TINY_ACT = ["cameras=wrist,front", "image_size=32x48", "tactile_size=32x48", "hidden_dim=64",
            "feedforward_dim=128", "encoder_layers=1", "decoder_layers=1", "heads=4", "horizon=10",
            "steps=3", "val_every=3", "val_samples=4", "threads=1"]


def test_wilson_interval_known_values():
    assert wilson_interval(17, 20) == pytest.approx((0.6396, 0.9476), abs=1e-4)
    assert wilson_interval(0, 20) == pytest.approx((0.0, 0.1611), abs=1e-4)
    assert wilson_interval(20, 20) == pytest.approx((0.8389, 1.0), abs=1e-4)


def test_summary_of_hand_made_trials():
    trials = [Trial(1, True, False, "plugged in", 150, 0.2), Trial(2, False, True, "dropped plug (away)", 90, 0.5),
              Trial(3, False, False, "step limit", 300, 0.1), Trial(4, True, False, "plugged in", 170, 0.4)]
    summary = summarize(trials)
    assert summary["success_rate"] == 0.5 and summary["trials"] == 4
    assert summary["failure_reasons"] == {"dropped plug (away)": 1, "step limit": 1}
    assert summary["mean_episode_length"] == 177.5
    assert summary["strain_median"] == pytest.approx(0.3)
    assert summary["wilson_95"] == pytest.approx(list(wilson_interval(2, 4)))


def test_tangential_strain_is_the_mean_magnitude():
    tactile = np.zeros((2, 2, 3), np.float32)
    tactile[0, 0, 1:] = (3.0, 4.0)
    assert tangential_strain(tactile) == pytest.approx(5.0 / 4)


def test_seeded_trials_repeat_in_workers(small_bags, tmp_path):
    checkpoint = tmp_path / "act.pt"
    train("act", small_bags, make_config("act", "cpu", "visuotactile", overrides=TINY_ACT), checkpoint,
          cache_dir=tmp_path / "cache", progress=False, log=lambda *a: None)
    one = evaluate(checkpoint, "usb_plug", trials=2, workers=1, max_steps=8)
    two = evaluate(checkpoint, "usb_plug", trials=2, workers=2, max_steps=8)
    assert one["per_trial"] == two["per_trial"]
    assert [t["seed"] for t in one["per_trial"]] == [1000, 1001]
    assert all(t["steps"] == 8 and t["reason"] == "step limit" for t in one["per_trial"])
    assert one["pad"] == "test" and one["noise"] == 0.0025
