"""`vital tsne`: the paper's t-SNE figure of one validation demonstration's latents.

Vision latents (one camera) and tactile latents of every timestep, before pretraining (the same
seeded initialisation) and after, embedded together with scikit-learn's TSNE: colour is the
timestep, marker the modality. Aligned modalities trace the demonstration together.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from sklearn.manifold import TSNE  # noqa: E402

from ..data.dataset import Preprocessing, load_episodes, split_episodes  # noqa: E402
from ..models.normalisation import Normaliser
from ..models.pretraining.modeling_pretraining import build_model, load_encoders  # noqa: E402


@torch.no_grad()
def latents(model, episode, norm: Normaliser, camera_index: int, chunk: int = 32):
    """(vision latents (T, D), tactile latents (T, D)) of every timestep of ``episode``."""
    model.eval()
    vision, touch = [], []
    for start in range(0, len(episode), chunk):
        steps = np.arange(start, min(start + chunk, len(episode)))
        images = norm.images(episode.images[steps][:, camera_index])
        tactile = norm.tactile(episode.tactile[steps])
        position = norm.position(episode.state[steps])
        vision.append(model.vision_head(model.vision_encoder(images)))
        touch.append(model.tactile_head(model.tactile_encoder(tactile), position))
    return torch.cat(vision).numpy(), torch.cat(touch).numpy()


def tsne_figure(bags: Path, encoders: Path, out: Path, camera: str = "front", episode: int = 0,
                cache_dir: Path | None = None, seed: int = 0) -> Path:
    blob = load_encoders(encoders)
    config, norm = blob["config"], Normaliser(blob["stats"])
    if camera not in config.cameras:
        raise ValueError(f"camera {camera!r} was not pretrained; cameras: {', '.join(config.cameras)}")
    _, val = split_episodes(load_episodes(bags, Preprocessing.of(config), cache_dir), config.val_fraction,
                            config.split_seed)
    if not val:
        raise ValueError(f"no validation demonstration under {bags}")
    demo = val[min(episode, len(val) - 1)]
    before = build_model(config)
    after = build_model(config)
    after.vision_encoder.load_state_dict(blob["vision_encoder"])
    after.tactile_encoder.load_state_dict(blob["tactile_encoder"])
    after.vision_head.load_state_dict(blob["heads"]["vision"])
    after.tactile_head.load_state_dict(blob["heads"]["tactile"])

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.8))
    c = config.cameras.index(camera)
    for ax, (title, model) in zip(axes, (("before pretraining", before), ("after pretraining", after))):
        vision, touch = latents(model, demo, norm, c)
        points = TSNE(n_components=2, perplexity=min(30, len(demo) - 1), random_state=seed,
                      init="pca").fit_transform(np.concatenate([vision, touch]))
        steps = np.arange(len(demo))
        shown = ax.scatter(*points[:len(demo)].T, c=steps, cmap="viridis", marker="o", s=18, label=f"vision ({camera})")
        ax.scatter(*points[len(demo):].T, c=steps, cmap="viridis", marker="^", s=22, edgecolors="k",
                   linewidths=0.3, label="tactile")
        ax.set_title(title)
        ax.set_xticks([]), ax.set_yticks([])
        ax.legend(loc="best", fontsize=8)
    fig.colorbar(shown, ax=axes.tolist(), label="timestep")
    fig.suptitle(f"t-SNE of one validation demonstration ({Path(demo.name).name}, {len(demo)} steps)")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out
