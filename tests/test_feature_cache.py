"""Cached frozen-encoder features (`PolicyConfig.cache_features`): the fast path gives the full
model's outputs on the same inputs, every encoder is frozen, features are stored once and keyed by
the encoders' weights. Real bags, real policies."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from vital.feature_cache import attach_features, encoder_digest
from test_policies import TINY  # the same tiny models
from vital.train import load_policy, make_config, setup, train, windows

@pytest.fixture(scope="module")
def episode_cache(small_bags, tmp_path_factory):
    """One decoded copy of small_bags for the module (features go beside it, in ../features)."""
    return tmp_path_factory.mktemp("shared") / "episodes"


def _chunk(policy, batch, seed=0):
    generator = torch.Generator().manual_seed(seed)
    if policy.name == "diffusion":
        return policy.predict_chunk(batch, generator=generator)
    return policy.predict_chunk(batch)


@pytest.mark.parametrize("name,extra", [("act", ()), ("diffusion", ()), ("act", ("token_projection=per_position",))],
                         ids=["act", "diffusion", "act-per_position"])
@pytest.mark.parametrize("modality", ["visuotactile", "vision", "tactile"])
def test_cached_features_give_the_full_models_outputs(name, extra, modality, small_bags, episode_cache):
    config = make_config(name, "cpu", modality, overrides=TINY[name] + ["cache_features=true", *extra])
    policy, _, train_eps, _ = setup(name, small_bags, config, episode_cache)
    encoders = [*policy.vision_encoders(), getattr(policy, "tactile_encoder", None)]
    assert all(not p.requires_grad for e in encoders if e is not None for p in e.parameters())
    assert any(p.requires_grad for p in policy.parameters())  # the rest trains
    picks = [(0, 3), (1, 17), (0, 30)]
    fast = windows(train_eps, picks, config)
    full = windows(train_eps, picks, dataclasses.replace(config, cache_features=False))
    assert "images" not in fast and "tactile" not in fast
    assert ("image_features" in fast) == policy.config.uses_vision and ("tactile_features" in fast) == policy.config.uses_tactile
    policy.eval()
    torch.testing.assert_close(_chunk(policy, fast), _chunk(policy, full), rtol=1e-4, atol=1e-5)


def test_features_are_stored_once_and_keyed_by_the_encoders(small_bags, tmp_path):
    config = make_config("act", "cpu", "visuotactile", overrides=TINY["act"] + ["cache_features=true"])
    policy, _, train_eps, val_eps = setup("act", small_bags, config, tmp_path / "episodes")
    root = tmp_path / "features"
    assert len(list(root.iterdir())) == len(train_eps) + len(val_eps)
    messages = []
    attach_features(policy, train_eps, tmp_path / "episodes", progress=False, log=messages.append)
    assert not messages  # every entry came from the cache
    assert isinstance(train_eps[0].features["image_features"], np.memmap)
    before = encoder_digest(policy)
    with torch.no_grad():
        policy.vision_encoder.conv1.weight.add_(0.01)
    assert encoder_digest(policy) != before
    attach_features(policy, train_eps, tmp_path / "episodes", progress=False, log=messages.append)
    assert messages and f"computed {len(train_eps)} of {len(train_eps)}" in messages[0]


def test_training_on_cached_features_deploys_with_live_encoders(small_bags, tmp_path):
    """A run with cached features trains, saves a policy whose encoders are those it was trained on
    (random here, frozen), and that policy acts on live observations."""
    config = make_config("act", "cpu", "visuotactile",
                         overrides=TINY["act"] + ["cache_features=true", "steps=3", "val_every=3", "val_samples=4"])
    metrics = train("act", small_bags, config, tmp_path / "act.pt", cache_dir=tmp_path / "episodes", progress=False,
                    log=lambda *a: None)
    assert math.isfinite(metrics["val_loss"])
    policy = load_policy(tmp_path / "act.pt", "visuotactile")
    torch.manual_seed(0)
    reference = setup("act", small_bags, config, tmp_path / "episodes")[0]  # the same seeded, frozen encoders
    torch.testing.assert_close(policy.vision_encoder.state_dict(), reference.vision_encoder.state_dict())
    goal = policy.select_action({"images": {c: np.zeros((48, 64, 3), np.uint8) for c in ("wrist", "front")},
                                 "tactile": np.zeros((240, 320, 3), np.float32), "ee_pos": np.array([0.5, 0, 0.2]),
                                 "gripper_width": 0.02})
    assert goal.shape == (4,) and np.all(np.isfinite(goal))
