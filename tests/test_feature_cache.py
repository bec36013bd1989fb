"""Cached frozen-encoder features (`PolicyConfig.cache_features`): the fast path gives the full
model's outputs on the same inputs, every encoder is frozen, features are stored once and keyed by
the encoders' weights. Real bags, real policies."""

import dataclasses
import math
import os

import numpy as np
import pytest
import torch

from vital.data.feature_cache import attach_features, encoder_digest, feature_stats
from test_policies import TINY  # the same tiny models
from vital.training.train import load_policy, make_config, setup, train, windows

@pytest.fixture(scope="module")
def episode_cache(small_bags, tmp_path_factory):
    """One decoded copy of small_bags for the module (features go beside it, in ../features)."""
    return tmp_path_factory.mktemp("shared") / "episodes"


def _chunk(policy, batch, seed=0):
    generator = torch.Generator().manual_seed(seed)
    if policy.name == "diffusion":
        return policy.predict_chunk(batch, generator=generator)
    return policy.predict_chunk(batch)


@pytest.mark.parametrize("name,extra", [("act", ()), ("diffusion", ()), ("act", ("token_projection=per_position",)),
                                        ("act", ("standardize_features=true",)),
                                        ("diffusion", ("standardize_features=true",)),
                                        ("act", ("finetune_layer4=true",)), ("diffusion", ("finetune_layer4=true",)),
                                        ("act", ("keypoints=4",)), ("diffusion", ("keypoints=4", "keypoint_layer=3"))],
                         ids=["act", "diffusion", "act-per_position", "act-standardized", "diffusion-standardized",
                              "act-layer4", "diffusion-layer4", "act-keypoints", "diffusion-keypoints"])
@pytest.mark.parametrize("modality", ["visuotactile", "vision", "tactile"])
def test_cached_features_give_the_full_models_outputs(name, extra, modality, small_bags, episode_cache):
    config = make_config(name, "cpu", modality, overrides=TINY[name] + ["cache_features=true", *extra])
    policy, _, train_eps, _ = setup(name, small_bags, config, episode_cache)
    encoders = [*policy.vision_encoders(), getattr(policy, "tactile_encoder", None)]
    tuned = {id(p) for e in policy.vision_encoders() for p in e.layer4.parameters()} if config.finetune_layer4 else set()
    assert all(p.requires_grad == (id(p) in tuned) for e in encoders if e is not None for p in e.parameters())
    assert any(p.requires_grad for p in policy.parameters())  # the rest trains
    picks = [(0, 3), (1, 17), (0, 30)]
    fast = windows(train_eps, picks, config)
    full = windows(train_eps, picks, dataclasses.replace(config, cache_features=False, standardize_features=False,
                                                 finetune_layer4=False))
    assert "images" not in fast and "tactile" not in fast
    assert ("image_features" in fast) == policy.config.uses_vision and ("tactile_features" in fast) == policy.config.uses_tactile
    if config.finetune_layer4 and config.uses_vision:  # the cache holds layer3's maps of the 32 x 48 images
        assert fast["image_features"].shape[2:] == (256, 2, 3)
    if config.keypoints and config.uses_vision:  # the keypoint layer's: layer2 (128, 4 x 6) or layer3
        assert fast["image_features"].shape[2:] == {2: (128, 4, 6), 3: (256, 2, 3)}[config.keypoint_layer]
        assert all(p.requires_grad for p in policy.keypoint_heads.parameters())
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


def test_standardized_features_are_centred_scaled_and_saved_with_the_policy(small_bags, tmp_path):
    """`standardize_features`: the policy reads each feature at mean 0, std 1 over the training
    frames; the statistics travel in the checkpoint, so the deployed policy reads live maps the same
    way; the cache's keys do not depend on them; without cache_features it is refused."""
    with pytest.raises(ValueError, match="standardize_features needs cache_features"):
        make_config("act", "cpu", "vision", overrides=["standardize_features=true"])
    config = make_config("act", "cpu", "visuotactile", overrides=TINY["act"] + [
        "cache_features=true", "standardize_features=true", "steps=2", "val_every=2", "val_samples=4"])
    policy, _, train_eps, _ = setup("act", small_bags, config, tmp_path / "episodes")
    for name, frames in (("image_features", np.concatenate([e.features["image_features"][::4] for e in train_eps])),
                         ("tactile_features", np.concatenate([e.features["tactile_features"][::4] for e in train_eps]))):
        raw = torch.from_numpy(np.asarray(frames))
        read = policy.norm.features(name, raw)
        assert not torch.allclose(read, raw)
        spread = raw.double().std(dim=0, unbiased=False)
        live = spread > 0.02 * spread.median()  # units that fire on these frames (the rest: divided by a floor)
        torch.testing.assert_close(read.mean(dim=0), torch.zeros_like(read[0]), atol=1e-3, rtol=0)
        torch.testing.assert_close(read.std(dim=0, unbiased=False)[live], torch.ones_like(read[0])[live], atol=1e-3,
                                   rtol=1e-3)
    assert set(feature_stats(train_eps)) == {"image_features", "tactile_features"}
    plain = make_config("act", "cpu", "visuotactile", overrides=TINY["act"] + ["cache_features=true"])
    assert encoder_digest(policy) == encoder_digest(setup("act", small_bags, plain, tmp_path / "episodes")[0])

    train("act", small_bags, config, tmp_path / "act.pt", cache_dir=tmp_path / "episodes", progress=False,
          log=lambda *a: None)
    deployed = load_policy(tmp_path / "act.pt", "visuotactile")
    trained, _, train_eps, _ = setup("act", small_bags, config, tmp_path / "episodes")
    trained.load_state_dict(deployed.state_dict())
    trained.eval()
    picks = [(0, 3), (1, 17)]
    full = windows(train_eps, picks, dataclasses.replace(config, cache_features=False, standardize_features=False,
                                                 finetune_layer4=False))
    fast = windows(train_eps, picks, config)
    torch.testing.assert_close(deployed.predict_chunk(full), trained.predict_chunk(fast), rtol=1e-4, atol=1e-5)


def test_finetune_layer4_trains_the_last_stage_alone(small_bags, tmp_path):
    """`finetune_layer4`: training on cached layer3 maps moves the vision encoder's layer4 and nothing
    before it (nor the tactile encoder); the saved policy deploys on live images."""
    with pytest.raises(ValueError, match="finetune_layer4 trains on cached layer3 maps"):
        make_config("act", "cpu", "vision", overrides=["finetune_layer4=true"])
    config = make_config("act", "cpu", "visuotactile", overrides=TINY["act"] + [
        "cache_features=true", "finetune_layer4=true", "steps=3", "val_every=3", "val_samples=4", "lr_backbone=1e-2"])
    train("act", small_bags, config, tmp_path / "act.pt", cache_dir=tmp_path / "episodes", progress=False,
          log=lambda *a: None)
    trained = load_policy(tmp_path / "act.pt", "visuotactile")
    torch.manual_seed(0)
    start = setup("act", small_bags, config, tmp_path / "episodes")[0]
    for name, before in start.vision_encoder.state_dict().items():
        after = trained.vision_encoder.state_dict()[name]
        if name.startswith("layer4.") and name.endswith("conv1.weight"):
            assert not torch.allclose(before, after), name
        elif not name.startswith("layer4."):
            torch.testing.assert_close(before, after, msg=name)
    torch.testing.assert_close(start.tactile_encoder.state_dict(), trained.tactile_encoder.state_dict())
    goal = trained.select_action({"images": {c: np.zeros((48, 64, 3), np.uint8) for c in ("wrist", "front")},
                                  "tactile": np.zeros((240, 320, 3), np.float32), "ee_pos": np.array([0.5, 0, 0.2]),
                                  "gripper_width": 0.02})
    assert goal.shape == (4,) and np.all(np.isfinite(goal))


def test_caches_keep_under_their_limit_dropping_the_least_recently_used(small_bags, tmp_path, monkeypatch):
    """$VITAL_CACHE_GB bounds each cache folder: once over it, the entries used longest ago go
    first, never one the run is using; a killed writer's partial entry goes when an hour old."""
    from vital.data.dataset import Preprocessing, load_episodes, mark_used, partial_entry, prune_cache, store_entry

    episodes = tmp_path / "episodes"
    small = Preprocessing(cameras=("wrist",), image_size=(24, 32), tactile_size=(24, 32))
    first = {e.key for e in load_episodes(small_bags, small, cache_dir=episodes)}
    entry_bytes = max(sum(f.stat().st_size for f in (episodes / key).iterdir()) for key in first)
    monkeypatch.setenv("VITAL_CACHE_GB", str(1.5 * entry_bytes / 2**30))  # room for one entry and a half
    again = load_episodes(small_bags, small, cache_dir=episodes)  # all three in use: none removed
    assert {e.key for e in again} == first == {p.name for p in episodes.iterdir()}
    other = Preprocessing(cameras=("front",), image_size=(24, 32), tactile_size=(24, 32))
    second = {e.key for e in load_episodes(small_bags, other, cache_dir=episodes)}
    assert {p.name for p in episodes.iterdir()} == second  # the first set, used longest ago, went

    root = tmp_path / "entries"  # by hand: which entries go, in which order
    for name, used in (("a", 100), ("b", 300), ("c", 200), ("d", 400)):
        store_entry(root / name, {"x": np.zeros(1000, np.float32)}, {})
        os.utime(root / name / "done", (used, used))
    mark_used(root / "a")  # used now: the newest
    partial, fresh_partial, other_file = root / "e.tmp123", root / "f.tmp456", root / "notes.txt"
    partial.mkdir(), fresh_partial.mkdir(), other_file.write_text("not an entry")
    os.utime(partial, (0, 0))
    size = sum(f.stat().st_size for f in (root / "a").iterdir())
    lines = []
    assert prune_cache(root, keep={"c"}, limit=2 * size, log=lines.append) == ["e.tmp123", "b", "d"]
    assert sorted(p.name for p in root.iterdir()) == ["a", "c", "f.tmp456", "notes.txt"]
    assert lines[0] == f"cache: removed 1 partial entries of {root} left by killed writers"
    assert len(lines) == 2 and lines[1].startswith(f"cache: removed 2 least recently used entries of {root}")
    assert partial_entry(root / "a").name == f"a.tmp{os.getpid()}"  # the name prune_cache knows as partial
    assert prune_cache(root, keep=set(), limit=2 * size) == []
    monkeypatch.setenv("VITAL_CACHE_GB", "lots")
    with pytest.raises(ValueError, match="VITAL_CACHE_GB='lots' is not a number of GiB"):
        prune_cache(root, keep=set())


def test_feature_cache_keeps_under_its_limit_and_keeps_what_the_run_uses(small_bags, tmp_path, monkeypatch):
    config = make_config("act", "cpu", "visuotactile", overrides=TINY["act"] + ["cache_features=true"])
    policy, _, train_eps, val_eps = setup("act", small_bags, config, tmp_path / "episodes")
    root = tmp_path / "features"
    old = {p.name for p in root.iterdir()}
    monkeypatch.setenv("VITAL_CACHE_GB", "1e-9")  # smaller than any entry: only those in use stay
    with torch.no_grad():
        policy.vision_encoder.conv1.weight.add_(0.01)  # other encoders: other entries
    messages = []
    attach_features(policy, train_eps, tmp_path / "episodes", progress=False, log=messages.append)
    kept = {p.name for p in root.iterdir()}
    assert len(kept) == len(train_eps) and not kept & old
    assert any(line.startswith(f"cache: removed {len(old)} least recently used entries of {root}") for line in messages)
    assert all(np.isfinite(e.features["image_features"]).all() for e in train_eps)  # the run's own are intact
