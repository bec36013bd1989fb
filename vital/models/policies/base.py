"""What every policy shares: its configuration base, the observation encoders' inputs, normalisation
buffers, and the `Policy` interface that the trainer, the evaluator and policy_node call.

    policy.reset(seed)                   # new episode: clears ensembling / queued actions; a seed
                                         # fixes the policy's own sampling noise (DP) so it replays
    goal = policy.select_action(obs)     # obs: raw arrays of one step -> goal (4,) numpy
    chunk = policy.predict_chunk(batch)  # (B, horizon, 4) goals, unnormalised
    loss, info = policy(batch)           # training loss on a batch from vital.training.train

Batches hold raw float tensors (``images`` (B, C, 3, H, W) in 0..1, ``tactile`` (B, 3, h, w) px,
``state`` (B, 4) m, ``objects`` (B, n_objects * 7) m and quaternions (state modality only), ``action`` (B, horizon, 4) goals in m, ``action_is_pad`` (B, horizon) bool);
policies normalise inside with the statistics they were built with, which travel in the checkpoint.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from ...data.dataset import fit
from ...data.features import CAMERA_NAMES
from ..encoders import LAYER_CHANNELS
from ..normalisation import Normalisation
from ..config import contents_of
from ..pretraining.modeling_pretraining import load_encoders
from .augment import random_shift
from .chunking import ChunkQueue
from .keypoints import KeypointHead

PAPER_MODALITIES = ("vision", "visuotactile", "tactile")
# "state": privileged simulation state (EE, gripper, the objects' poses), no images: a baseline that
# checks the data, action encoding and control path, not a deployable policy (sim-only input)
MODALITIES = (*PAPER_MODALITIES, "state")
LR_SCHEDULES = ("constant", "cosine")


@dataclass(frozen=True)
class PolicyConfig:
    """Settings every policy has. Sizes are (height, width) px.

    Attributes:
        modality: "vision" (cameras + state), "visuotactile" (+ GelSight), "tactile" (GelSight + state)
            or "state" (EE, gripper and the objects' poses from `/sim/object_poses`: sim-only).
        cameras, image_size, tactile_size, tactile_lag: observation preprocessing (see vital.data.dataset).
        horizon: actions predicted per query.
        encoders: a `vital pretrain` file whose encoders initialise the policy's, or None (random).
        freeze_tactile: keep a pretrained tactile encoder fixed (the authors' code does).
        freeze_vision: keep the vision encoder(s) fixed too (default: fine-tuned at lr_backbone).
        cache_features: train on encoder features computed once per frame and cached
            (`vital.data.feature_cache`): every encoder is then frozen, random ones included, and a step
            costs the transformer or UNet alone. Inference runs the same frozen encoders on the
            live images, so deployment is unchanged.
        finetune_layer4: with cache_features, the cache holds the vision encoders' layer3 maps and
            their last stage (layer4, 8.4 M of a ResNet-18's 11.2 M weights) trains at lr_backbone on
            them: the task reshapes the features at a fraction of a fine-tuned step's cost (the
            tactile encoder and the vision encoders' earlier layers stay frozen).
        standardize_features: with cache_features, each encoder feature (camera, channel, map cell)
            is standardised by its mean and std over the training frames before the policy reads
            it, as a linear probe reads them (docs/results/analysis/feature_probe.py); live and
            cached maps alike, so deployment sees what training saw. Post-ReLU maps are
            non-negative with scales that differ by orders of magnitude between channels: under
            Adam a first-layer weight moves its output in proportion to its input's scale.
        keypoints: K > 0 reads each camera as K learned keypoints instead of its layer4 map: a
            spatial softmax over the vision encoders' ``keypoint_layer`` maps (`vital.models.policies.keypoints`,
            one head per camera, trained at lr), where the policy locates objects by numbers that move
            with them; with cache_features the cache holds those maps. Vision modalities only
            (ignored by the others); not with finetune_layer4 or standardize_features.
        keypoint_layer: the encoder stage the keypoints read (1: 64 channels at 1/4 of the image,
            12 x 16 cells at 48 x 64, the best measured for cube_stack's grasp (docs/results/recipe.md,
            session 14); 2: 128 at 1/8, 6 x 8 cells; 3: 256 at 1/16).
        steps, batch_size, lr, lr_backbone, weight_decay: optimisation.
        lr_schedule: "constant" or "cosine" (decay to 0 at ``steps``), after ``warmup_steps`` of
            linear warm-up.
        ema_decay: an exponential moving average of the weights, evaluated and saved instead of
            the raw ones (0: off).
        relative_objects: the state modality also reads each object's position relative to the
            EE (object xyz - EE xyz), beside its world pose.
        random_shift: during training each camera image is moved by a random whole-pixel offset of
            up to this many px each way, its border repeated (`vital.models.policies.augment`; 0: off).
            Never at validation or inference; not with cache_features (no images to move).
        state_dropout: during training each sample's EE position input is replaced by its training
            mean (0 once normalised) with this probability, the gripper width kept: against the
            shortcut of reading the target off the arm's own path instead of the images (0: off).
            ACT's actions stay relative to the true EE, and the state modality's object positions
            relative to the EE still carry it; never at validation or inference.
        val_every: steps between validation passes; val_samples: validation windows.
        val_fraction, split_seed: the episode split (paper: 80/20); seed: init and sampling.
        idle_frames: leading frames kept where the operator has not started moving yet (the rest
            are trimmed, `vital.data.dataset.trim_idle_start`; -1 keeps all).
        threads: torch CPU threads (0: torch's default).
    """

    # what `load_policy(overrides=...)` (`vital eval --set`, policy_node's `set`) may change on a trained
    # policy: how it acts from what it learnt; each policy's config names its own
    DEPLOYMENT_FIELDS = ()

    modality: str = "visuotactile"
    cameras: tuple[str, ...] = CAMERA_NAMES
    image_size: tuple[int, int] = (240, 320)
    tactile_size: tuple[int, int] = (240, 320)
    tactile_lag: int = 0
    horizon: int = 20
    encoders: str | None = None
    freeze_tactile: bool = True
    freeze_vision: bool = False
    cache_features: bool = False
    finetune_layer4: bool = False
    standardize_features: bool = False
    keypoints: int = 0
    keypoint_layer: int = 2
    steps: int = 20000
    batch_size: int = 8
    lr: float = 1e-4
    lr_backbone: float = 1e-5
    weight_decay: float = 1e-4
    lr_schedule: str = "constant"
    warmup_steps: int = 0
    ema_decay: float = 0.0
    relative_objects: bool = True
    val_every: int = 500
    val_samples: int = 256
    val_fraction: float = 0.2
    split_seed: int = 0
    seed: int = 0
    threads: int = 0
    idle_frames: int = 2
    random_shift: int = 0
    state_dropout: float = 0.0

    def __post_init__(self) -> None:
        if self.idle_frames < -1:
            raise ValueError(f"{type(self).__name__}.idle_frames must be >= -1 (-1 keeps all), got {self.idle_frames}")
        if self.modality not in MODALITIES:
            raise ValueError(f"{type(self).__name__}.modality must be one of {', '.join(MODALITIES)}, got {self.modality!r}")
        for name in ("horizon", "steps", "batch_size", "val_every", "val_samples"):
            if getattr(self, name) < (0 if name == "steps" else 1):
                raise ValueError(f"{type(self).__name__}.{name} has an invalid value: {getattr(self, name)!r}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"{type(self).__name__}.lr_schedule must be one of {', '.join(LR_SCHEDULES)}, "
                             f"got {self.lr_schedule!r}")
        if not 0 <= self.ema_decay < 1:
            raise ValueError(f"{type(self).__name__}.ema_decay must be in [0, 1), got {self.ema_decay}")
        if self.warmup_steps < 0:
            raise ValueError(f"{type(self).__name__}.warmup_steps must be >= 0, got {self.warmup_steps}")
        if self.random_shift < 0:
            raise ValueError(f"{type(self).__name__}.random_shift must be >= 0, got {self.random_shift}")
        if not 0 <= self.state_dropout <= 1:
            raise ValueError(f"{type(self).__name__}.state_dropout must be in [0, 1], got {self.state_dropout}")
        if self.random_shift and self.cache_features:
            raise ValueError(f"{type(self).__name__}: random_shift moves camera images and cache_features trains "
                             "on features computed once from the unshifted ones; choose one")
        if self.finetune_layer4 and not self.cache_features:
            raise ValueError(f"{type(self).__name__}: finetune_layer4 trains on cached layer3 maps: it needs "
                             "cache_features (without it, freeze_vision=false fine-tunes every layer)")
        if self.finetune_layer4 and self.standardize_features:
            raise ValueError(f"{type(self).__name__}: standardize_features fixes the statistics of maps that "
                             "finetune_layer4 keeps changing; choose one")
        if self.standardize_features and not self.cache_features:
            raise ValueError(f"{type(self).__name__}: standardize_features needs cache_features (fixed encoders whose "
                             "features have fixed statistics)")
        if self.keypoints < 0 or self.keypoint_layer not in (1, 2, 3, 4):
            raise ValueError(f"{type(self).__name__}: keypoints must be >= 0 and keypoint_layer one of 1-4, got "
                             f"{self.keypoints} and {self.keypoint_layer}")
        if self.keypoints and (self.finetune_layer4 or self.standardize_features):
            raise ValueError(f"{type(self).__name__}: keypoints read the vision maps through their own heads; "
                             "not with finetune_layer4 or standardize_features")
        for name in ("lr", "lr_backbone"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{type(self).__name__}.{name} must be positive, got {getattr(self, name)!r}")

    @property
    def uses_vision(self) -> bool:
        return self.modality in ("vision", "visuotactile")

    @property
    def vision_cache_layer(self) -> int:
        """The vision encoders' stage whose maps the feature cache holds (`vital.data.feature_cache`)."""
        if self.keypoints:
            return self.keypoint_layer
        return 3 if self.finetune_layer4 else 4

    @property
    def uses_tactile(self) -> bool:
        return self.modality in ("visuotactile", "tactile")

    @property
    def objects(self) -> bool:
        """Whether the policy reads the objects' poses (`vital.data.dataset.Preprocessing.objects`)."""
        return self.modality == "state"


def to_ee_frame(goal: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
    """Goal chunks (B, T, 4) -> the same relative to each observation's EE position (goal xyz - EE
    xyz; the gripper width as it is): the policies' ``relative_actions`` encoding."""
    goal = goal.clone()
    goal[..., :3] -= state[:, None, :3]
    return goal


def from_ee_frame(relative: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
    """The inverse of `to_ee_frame`: world-frame goal chunks."""
    goal = relative.clone()
    goal[..., :3] += state[:, None, :3]
    return goal


class Policy(nn.Module):
    """Base class. Subclasses set ``name`` and implement ``forward`` and ``predict_chunk``;
    ``select_action`` turns chunks into one goal per step (ensembling or a queue)."""

    name = ""
    config_class = PolicyConfig
    chunks: ChunkQueue | None = None  # set by policies that execute queued chunks (DP; ACT without ensembling)
    sampling_generator: torch.Generator | None = None  # set by reset(seed)

    def __init__(self, config: PolicyConfig, stats: dict) -> None:
        super().__init__()
        self.config = config
        self.stats = stats
        self.norm = Normalisation(stats)
        if config.keypoints and config.uses_vision:
            self.keypoint_heads = nn.ModuleList([KeypointHead(LAYER_CHANNELS[config.keypoint_layer], config.keypoints)
                                                 for _ in config.cameras])

    @property
    def device(self) -> torch.device:
        """Where the policy's weights are (its normalisation buffers always exist)."""
        return self.norm.state_mean.device

    def reset(self, seed: int | None = None) -> None:
        """A new episode: clear what carries over from the last one. ``seed`` seeds the generator of
        the policy's own sampling noise (`sampling_generator`: Diffusion Policy's denoising), so a
        seeded episode replays exactly; None leaves the noise to torch's global generator."""
        self.sampling_generator = None if seed is None else torch.Generator().manual_seed(seed)

    @torch.no_grad()
    def select_action(self, obs: dict) -> np.ndarray:
        raise NotImplementedError

    def predict_chunk(self, batch: dict) -> torch.Tensor:
        raise NotImplementedError

    def plan_ahead(self, ticks: int, background: bool = True) -> None:
        """Plan each chunk ``ticks`` ticks before the queue runs out, on a worker thread with
        ``background`` (`ChunkQueue`); 0 plans when the queue is empty, as trained and evaluated."""
        if self.chunks is None:
            raise ValueError(f"{self.name} with temporal ensembling predicts a chunk every tick: it cannot plan ahead")
        self.chunks = ChunkQueue(self, self.chunks.execute, ticks, background)

    def vision_encoders(self) -> list[nn.Module]:
        """The ResNet-18s that read camera images (ACT: one shared; DP: one per camera)."""
        return [self.vision_encoder] if hasattr(self, "vision_encoder") else list(getattr(self, "camera_encoders", []))

    def for_inference(self) -> Policy:
        """Eval mode, with the ResNet-18s' weights in channels-last layout: a call on one image (the
        tactile encoder; DP's per-camera encoders at every re-plan) then takes oneDNN's fast path,
        about 2.4x faster on this CPU at 48 x 64; training batches are faster in the default layout."""
        for encoder in [*self.vision_encoders(), getattr(self, "tactile_encoder", None)]:
            if encoder is not None:
                encoder.to(memory_format=torch.channels_last)
        return self.eval()

    def freeze_encoders(self) -> None:
        """Fix the encoders the configuration keeps fixed: the vision ones with freeze_vision, a
        pretrained tactile one with freeze_tactile, and all of them with cache_features (but the vision
        encoders' layer4 with finetune_layer4)."""
        cfg = self.config
        if cfg.freeze_vision or cfg.cache_features:
            for encoder in self.vision_encoders():
                encoder.requires_grad_(False)
                if cfg.cache_features and cfg.finetune_layer4:
                    encoder.layer4.requires_grad_(True)
        if hasattr(self, "tactile_encoder") and (cfg.cache_features or (cfg.freeze_tactile and cfg.encoders)):
            self.tactile_encoder.requires_grad_(False)

    def image_features(self, batch: dict) -> torch.Tensor:
        """(B, cameras, 512, h, w): the vision encoders' maps of ``batch["images"]`` (randomly shifted in
        training mode with ``random_shift``), or the cached ones the batch carries as ``image_features``
        (`vital.data.feature_cache`); with ``keypoints`` each camera's keypoints instead, (B, cameras, K, 2)."""
        cfg = self.config
        maps = batch["image_features"] if "image_features" in batch else self.encode_images(batch, cfg.vision_cache_layer)
        if cfg.keypoints:
            return torch.stack([head(maps[:, c]) for c, head in enumerate(self.keypoint_heads)], dim=1)
        if cfg.finetune_layer4:  # layer3 maps, cached or live, through the training layer4
            maps = self._per_camera(lambda encoder, x: encoder.layer4(x), maps)
        return self.norm.features("image_features", maps)

    def encode_images(self, batch: dict, layer: int = 4) -> torch.Tensor:
        """(B, cameras, 512, h, w): the vision encoders' own maps of ``batch["images"]``; those of an earlier
        ``layer`` (what the feature cache stores, `PolicyConfig.vision_cache_layer`): layer3's (B, cameras,
        256, 2h, 2w), layer2's (B, cameras, 128, 4h, 4w)."""
        images = self.norm.images(batch["images"])  # (B, C, 3, H, W)
        if self.training and self.config.random_shift:
            images = random_shift(images.flatten(0, 1), self.config.random_shift).unflatten(0, images.shape[:2])
        return self._per_camera(lambda encoder, x: encoder(x, layer), images)

    def _per_camera(self, run, x: torch.Tensor) -> torch.Tensor:
        """``run(encoder, (B, ...))`` on each camera's slice of ``x`` (B, cameras, ...) with its encoder."""
        encoders = self.vision_encoders()
        if len(encoders) == 1:  # one encoder shared by the cameras: one call on every image
            return run(encoders[0], x.flatten(0, 1)).unflatten(0, x.shape[:2])
        return torch.stack([run(encoder, x[:, c]) for c, encoder in enumerate(encoders)], dim=1)

    def state_inputs(self, batch: dict) -> torch.Tensor:
        """(B, 4): the normalised state the policy reads; in training mode with ``state_dropout`` each
        sample's EE position is set to its mean (0) with that probability."""
        state = self.norm.state(batch["state"])
        if self.training and self.config.state_dropout:
            drop = torch.rand(len(state), 1, device=state.device) < self.config.state_dropout
            state = torch.cat([state[:, :3].masked_fill(drop, 0.0), state[:, 3:]], dim=1)
        return state

    def object_inputs(self, batch: dict) -> torch.Tensor:
        """(B, n_objects, 7 or 10): each object's normalised world pose and, with relative_objects,
        its normalised position relative to the EE (what a grasp or a placement is aimed by)."""
        parts = [self.norm.objects(batch["objects"]).unflatten(-1, (-1, 7))]
        if self.config.relative_objects:
            relative = batch["objects"].unflatten(-1, (-1, 7))[..., :3] - batch["state"][:, None, :3]
            parts.append(self.norm.objects_relative(relative.flatten(1)).unflatten(-1, (-1, 3)))
        return torch.cat(parts, dim=-1)

    def tactile_features(self, batch: dict) -> torch.Tensor:
        """(B, 512, h, w): the tactile encoder's map of ``batch["tactile"]``, or the cached ``tactile_features``
        (standardised with `standardize_features`)."""
        if "tactile_features" in batch:
            return self.norm.features("tactile_features", batch["tactile_features"])
        return self.norm.features("tactile_features", self.encode_tactile(batch))

    def encode_tactile(self, batch: dict) -> torch.Tensor:
        """(B, 512, h, w): the tactile encoder's own map of ``batch["tactile"]``."""
        return self.tactile_encoder(self.norm.tactile(batch["tactile"]))

    def set_feature_stats(self, stats: dict) -> None:
        """Add the encoder features' statistics ({"image_features": {"mean", "std"}, ...}, arrays shaped as
        one frame's maps) to the policy's normalisation, and to ``stats`` so that checkpoints carry them."""
        for name, values in stats.items():
            self.stats[name] = {part: np.asarray(v, dtype=np.float32).tolist() for part, v in values.items()}
            for part, value in values.items():
                buffer = torch.tensor(np.asarray(value), dtype=torch.float32, device=self.device)
                self.norm.register_buffer(f"{name}_{part}", buffer)

    def load_pretrained(self, path: str) -> None:
        """Initialise the encoders from a `vital pretrain` file; freeze the tactile one if configured."""
        blob = load_encoders(path)
        with contents_of(path, "encoders file"):
            for encoder in self.vision_encoders():
                encoder.load_state_dict(blob["vision_encoder"])
            if hasattr(self, "tactile_encoder"):
                self.tactile_encoder.load_state_dict(blob["tactile_encoder"])
                self.tactile_encoder.requires_grad_(not self.config.freeze_tactile)

    def optim_groups(self) -> list[dict]:
        """Parameter groups: the ResNet backbones at lr_backbone, the rest at lr; frozen ones left out."""
        backbone_ids = {id(p) for m in [*self.vision_encoders(), getattr(self, "tactile_encoder", None)] if m
                        for p in m.parameters()}
        trainable = [p for p in self.parameters() if p.requires_grad]
        return [{"params": [p for p in trainable if id(p) not in backbone_ids], "lr": self.config.lr},
                {"params": [p for p in trainable if id(p) in backbone_ids], "lr": self.config.lr_backbone}]

    def observation_batch(self, obs: dict) -> dict:
        """One step's raw observation -> a batch of one. ``obs`` as the lab gives it: "images"
        {camera: H x W x 3 uint8}, "tactile" H x W x 3, "ee_pos" (3), "gripper_width"; images and
        tactile are resized to the policy's sizes as the dataset does. Tensors on the policy's device."""
        cfg = self.config
        state = np.array([*obs["ee_pos"], obs["gripper_width"]], dtype=np.float32)
        batch = {"state": torch.from_numpy(state)[None]}
        if cfg.uses_vision:
            images = np.stack([fit(obs["images"][name], cfg.image_size) for name in cfg.cameras])
            batch["images"] = torch.from_numpy(images).float().div_(255.0).permute(0, 3, 1, 2).contiguous()[None]
        if cfg.uses_tactile:
            tactile = fit(np.asarray(obs["tactile"], dtype=np.float32), cfg.tactile_size)
            batch["tactile"] = torch.from_numpy(np.ascontiguousarray(tactile)).permute(2, 0, 1).contiguous()[None]
        if cfg.objects:
            if obs.get("objects") is None:
                raise ValueError(f"a state {self.name} policy needs the objects' poses (sim-only: /sim/object_poses); "
                                 "the observation has none")
            batch["objects"] = torch.from_numpy(np.asarray(obs["objects"], dtype=np.float32).reshape(1, -1))
        if self.device.type != "cpu":
            batch = {k: v.to(self.device) for k, v in batch.items()}
        return batch
