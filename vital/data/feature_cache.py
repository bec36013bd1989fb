"""Frozen encoders' features, computed once per frame and cached (`PolicyConfig.cache_features`).

    episodes = attach_features(policy, episodes, cache_dir)   # each episode.features filled
    batch = windows(episodes, picks, config)                   # then carries the features, no images

With every encoder frozen, a training step that runs the ResNet-18s recomputes the same maps for
the same frames again and again: on a CPU that is most of the step. Here each frame's maps are
computed once, with the policy's own encoders and normalisation, stored as float32 .npy files and
memory-mapped, under a key of the episode's cache entry, its trimmed span and the encoders' weights;
the policy reads them as it would read its encoders' outputs (`Policy.image_features`). With
`finetune_layer4` the vision maps stored are layer3's, and the policy runs its training layer4 on them;
with `keypoints`, those of `keypoint_layer`, which its keypoint heads read. Inference
runs the encoders on the live images, so a trained policy deploys as any other.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from .dataset import Episode, default_cache_dir, mark_used, prune_cache, store_entry

CACHE_VERSION = 1
NAMES = ("image_features", "tactile_features")


def encoder_digest(policy) -> str:
    """A digest of what the features depend on: the encoders' weights and the image and tactile
    normalisation, and the inputs' sizes."""
    digest = hashlib.blake2b(digest_size=16)
    cfg = policy.config
    digest.update(json.dumps({"version": CACHE_VERSION, "cameras": list(cfg.cameras) if cfg.uses_vision else [],
                              "image_size": list(cfg.image_size), "tactile_size": list(cfg.tactile_size),
                              "tactile": cfg.uses_tactile,
                              **({"layer3": True} if cfg.finetune_layer4 else {}),
                              **({"layer": cfg.keypoint_layer} if cfg.keypoints and cfg.uses_vision else {})}).encode())
    modules = [*policy.vision_encoders(), getattr(policy, "tactile_encoder", None), policy.norm]
    for module in modules:
        if module is None:
            continue
        for name, tensor in module.state_dict().items():
            if module is policy.norm and (not name.startswith(("image", "tactile")) or "features" in name):
                continue
            digest.update(name.encode())
            digest.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return digest.hexdigest()


@torch.no_grad()
def encode_episode(policy, episode: Episode, batch_size: int = 32) -> dict[str, np.ndarray]:
    """The policy's encoder maps of every frame of ``episode``, as float32 arrays."""
    cfg = policy.config
    device = policy.device
    out = {}
    for k in range(0, len(episode), batch_size):
        frames = slice(k, k + batch_size)
        batch = {}
        if cfg.uses_vision:
            images = torch.from_numpy(np.array(episode.images[frames]))
            batch["images"] = images.float().div_(255.0).permute(0, 1, 4, 2, 3).to(device)
            out.setdefault("image_features", []).append(policy.encode_images(batch, cfg.vision_cache_layer).float().cpu().numpy())
        if cfg.uses_tactile:
            tactile = torch.from_numpy(np.array(episode.tactile[frames])).float().permute(0, 3, 1, 2)
            batch["tactile"] = tactile.to(device)
            out.setdefault("tactile_features", []).append(policy.encode_tactile(batch).float().cpu().numpy())
    return {name: np.concatenate(parts) for name, parts in out.items()}


def attach_features(policy, episodes: list[Episode], cache_dir: Path | None = None, progress: bool = True,
                    log=print) -> list[Episode]:
    """Fill ``episode.features`` of each episode with its frames' encoder maps, from the feature
    cache (under ``cache_dir``/../features, beside the episode cache) or computed and stored there.
    Episodes loaded without a cache entry (hand-made ones) are computed and not stored."""
    root = Path(cache_dir or default_cache_dir()).parent / "features"
    digest = encoder_digest(policy)
    was_training = policy.training
    policy.eval()
    computed, used = 0, set()
    bar = tqdm(episodes, desc="encoder features", unit="episode", disable=not progress)
    for episode in bar:
        if not episode.key:
            episode.features = encode_episode(policy, episode)
            continue
        key = hashlib.blake2b(f"{episode.key}:{episode.offset}:{len(episode)}:{digest}".encode(),
                              digest_size=16).hexdigest()
        folder = root / key
        if not (folder / "done").is_file():
            store_entry(folder, encode_episode(policy, episode),
                        {"episode": episode.name, "offset": episode.offset, "frames": len(episode), "encoders": digest})
            computed += 1
        else:
            mark_used(folder)
        used.add(key)
        episode.features = {name: np.load(folder / f"{name}.npy", mmap_mode="r") for name in NAMES
                            if (folder / f"{name}.npy").is_file()}
    policy.train(was_training)
    if computed:
        log(f"encoder features: computed {computed} of {len(episodes)} episodes, cached under {root}")
    prune_cache(root, keep=used, log=log)
    return episodes


def feature_stats(episodes: list[Episode], stride: int = 4) -> dict[str, dict[str, np.ndarray]]:
    """Mean and std of every encoder feature (each camera, channel and map cell) over every
    ``stride``-th frame of ``episodes``' cached features: {"image_features": {"mean", "std"}, ...},
    each shaped as one frame's maps. A feature whose std is under 1% of the median feature's (a
    unit that never fires) is divided by that floor instead."""
    out = {}
    for name in NAMES:
        # Running sums, one episode at a time in float64: the frames are never all in memory at once.
        count, total, squares = 0, 0.0, 0.0
        for episode in episodes:
            if name not in episode.features:
                continue
            frames = np.asarray(episode.features[name][::stride], dtype=np.float64)
            count += len(frames)
            total = total + frames.sum(axis=0)
            squares = squares + np.square(frames).sum(axis=0)
        if not count:
            continue
        mean = total / count
        std = np.sqrt(np.maximum(squares / count - np.square(mean), 0.0))
        floor = max(0.01 * float(np.median(std)), 1e-6)
        out[name] = {"mean": mean.astype(np.float32), "std": np.maximum(std, floor).astype(np.float32)}
    return out
