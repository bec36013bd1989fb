"""How well frozen encoder features locate the objects: a linear probe.

    python docs/results/analysis/feature_probe.py BAGS --encoders runs/pre/encoders.pt [--encoders none] \
        [--image-size 48x64] [--cameras wrist,front] [--layer3] [--json OUT]

For each encoder set (a `vital pretrain` file, or ``none`` for the seeded random initialisation a
policy would get), the cpu profile's ACT visuo-tactile policy computes its frozen features of every
frame (`vital.data.feature_cache`, shared with training runs on cached features). A ridge regression
(scikit-learn, alpha chosen by cross-validation on the training episodes) then reads each object's
position relative to the EE from one frame's features; reported on the validation episodes (the
training run's own 80/20 split) as RMSE in mm per object and R^2. A cached-feature policy sees
these same maps, so what a linear read-out places is there for the policy to use. The bags must
record the sim-only object poses; they are decoded a second time for them (physics topics only),
so that the features' cache keys stay those of the training runs.

A second read-out asks what a grasp needs: each object's world x, y from the frames before
anything has moved it (the approach; ``approach``), where the relative positions above also score
the EE's own travel. Reported per axis in mm; a grasp of the 40 mm cube wants about 10 mm or less.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from sklearn.linear_model import RidgeCV

from vital.data.dataset import Preprocessing, load_episodes, trim_idle_start
from vital.training.train import make_config, setup


def relative_positions(bags: Path, config, names: list[str]) -> tuple[dict, dict, tuple[str, ...]]:
    """Each episode's (T, objects * 3) object positions minus the EE's, trimmed as training trims;
    its (S, objects * 2) world x, y over the first S frames, before any object moved 2 mm; and the
    objects' names."""
    prep = Preprocessing(cameras=(), image_size=config.image_size, tactile_size=config.tactile_size, objects=True,
                         tactile=False)
    out, still, objects = {}, {}, ()
    for episode in load_episodes(bags, prep):
        objects = episode.object_names
        if config.idle_frames >= 0:
            episode = trim_idle_start(episode, config.idle_frames)
        positions = episode.objects[:, :, :3]
        out[episode.name] = (positions - episode.state[:, None, :3]).reshape(len(episode), -1)
        moved = np.linalg.norm(positions - positions[:1], axis=-1).max(axis=1) > 0.002
        frames = int(np.argmax(moved)) if moved.any() else len(episode)
        still[episode.name] = positions[:frames, :, :2].reshape(frames, -1)
    missing = set(names) - set(out)
    if missing:
        raise SystemExit(f"feature_probe: no object poses for {len(missing)} episodes (e.g. {sorted(missing)[0]})")
    return out, still, objects


def ridge_fit(x_train, y_train, x_val):
    """Standardised ridge regression, alpha by cross-validation; the validation predictions."""
    mean, std = x_train.mean(0), x_train.std(0) + 1e-6
    ridge = RidgeCV(alphas=np.logspace(-1, 4, 11)).fit((x_train - mean) / std, y_train)
    return ridge.predict((x_val - mean) / std), float(ridge.alpha_)


def probe(bags: Path, encoders: str | None, image_size=(48, 64), cameras: str | None = None,
          layer3: bool = False) -> dict:
    overrides = ["cache_features=true", f"image_size={image_size[0]}x{image_size[1]}"]
    if cameras:
        overrides.append(f"cameras={cameras}")
    if layer3:  # the cache of finetune_layer4 runs holds the encoders' layer3 maps
        overrides.append("finetune_layer4=true")
    config = make_config("act", "cpu", "visuotactile", encoders, overrides)
    policy, _, train_eps, val_eps = setup("act", bags, config, progress=True)
    targets, still, names = relative_positions(bags, config, [e.name for e in train_eps + val_eps])

    def arrays(episodes, targets):
        x = np.concatenate([np.asarray(e.features["image_features"][:len(targets[e.name])]).reshape(
            len(targets[e.name]), -1) for e in episodes])
        y = np.concatenate([targets[e.name] for e in episodes])
        return x, y

    (x_train, y_train), (x_val, y_val) = arrays(train_eps, targets), arrays(val_eps, targets)
    x_train, y_train = x_train[::2], y_train[::2]  # every other frame: neighbours add little, the fit is O(n^3)
    predicted, alpha = ridge_fit(x_train, y_train, x_val)
    (xs_train, ys_train), (xs_val, ys_val) = arrays(train_eps, still), arrays(val_eps, still)
    still_predicted, still_alpha = ridge_fit(xs_train, ys_train, xs_val)
    still_rmse = 1000 * np.sqrt(((still_predicted - ys_val) ** 2).mean(0))  # (objects * 2,)
    still_spread = 1000 * ys_val.std(0)
    n_objects = y_val.shape[1] // 3
    errors = np.linalg.norm((predicted - y_val).reshape(-1, n_objects, 3), axis=-1)  # (frames, objects), m
    spread = np.linalg.norm((y_val - y_val.mean(0)).reshape(-1, n_objects, 3), axis=-1)
    r2 = 1 - ((predicted - y_val) ** 2).sum(0) / ((y_val - y_val.mean(0)) ** 2).sum(0)
    return {"encoders": encoders or "none (random, seed 0)", "image_size": list(image_size),
            "cameras": list(config.cameras), "maps": "layer3" if layer3 else "layer4",
            "feature_dim": int(x_train.shape[1]), "train_frames": len(x_train), "val_frames": len(x_val),
            "alpha": alpha,
            "approach": {"train_frames": len(xs_train), "val_frames": len(xs_val), "alpha": still_alpha,
                         "objects": {name: {"rmse_mm_xy": [float(v) for v in still_rmse[2 * i:2 * i + 2]],
                                            "spread_mm_xy": [float(v) for v in still_spread[2 * i:2 * i + 2]]}
                                     for i, name in enumerate(names)}},
            "objects": {name: {"rmse_mm": float(1000 * np.sqrt((errors[:, i] ** 2).mean())),
                               "median_mm": float(1000 * np.median(errors[:, i])),
                               "spread_rms_mm": float(1000 * np.sqrt((spread[:, i] ** 2).mean())),
                               "r2_xyz": [float(v) for v in r2[3 * i:3 * i + 3]]}
                        for i, name in enumerate(names)}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("bags", type=Path)
    p.add_argument("--encoders", action="append", required=True, help="a `vital pretrain` file, or none (repeatable)")
    p.add_argument("--image-size", default="48x64")
    p.add_argument("--cameras", help="comma-separated cameras (default: the profile's six)")
    p.add_argument("--layer3", action="store_true", help="read the encoders' layer3 maps instead of layer4's "
                   "(the feature cache of finetune_layer4 runs)")
    p.add_argument("--json", type=Path, help="write the results here too")
    args = p.parse_args(argv)
    size = tuple(int(v) for v in args.image_size.split("x"))
    results = [probe(args.bags, None if e == "none" else e, size, args.cameras, args.layer3) for e in args.encoders]
    for r in results:
        print(f"{r['encoders']}, {r['maps']} ({r['feature_dim']} features, {r['val_frames']} validation frames, alpha {r['alpha']:g}):")
        for name, o in r["objects"].items():
            print(f"  {name}: RMSE {o['rmse_mm']:.1f} mm (median {o['median_mm']:.1f}; the positions' own spread "
                  f"{o['spread_rms_mm']:.1f}), R^2 x/y/z {', '.join(f'{v:.2f}' for v in o['r2_xyz'])}")
        print(f"  approach ({r['approach']['val_frames']} validation frames before anything moved), world x, y:")
        for name, o in r["approach"]["objects"].items():
            print(f"  {name}: RMSE x {o['rmse_mm_xy'][0]:.1f}, y {o['rmse_mm_xy'][1]:.1f} mm "
                  f"(spread {o['spread_mm_xy'][0]:.1f}, {o['spread_mm_xy'][1]:.1f})")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
