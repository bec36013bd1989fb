"""Episode bags -> aligned 10 Hz arrays, cached; train/validation split; normalisation statistics.

    episodes = load_episodes("bags/usb_plug", Preprocessing(image_size=(48, 64)))
    train, val = split_episodes(episodes, val_fraction=0.2, seed=0)

Alignment: the EE pose stream (one message per sim step) is the clock. Sensors (cameras, GelSight,
gripper) are matched by header stamp: the latest frame stamped at or before the step. The goal of
step i is the latest goal sent before step i + 1 (so an operator answering a little after the step
still counts for it; with no new goal the previous one holds).

Decoding (JPEG, resizing) happens once per bag and preprocessing: the arrays are cached as .npy
files under a key of the bag's bytes and the preprocessing options, and memory-mapped afterwards.
A bag that cannot be read is skipped with one line on stderr naming it and the reason.

Object poses (privileged state, ``Preprocessing(objects=True)``) come from the sim-only
/sim/object_poses topic, aligned like the sensors; a bag without it (a real robot's, or a sim bag
recorded before the topic existed) is then skipped with that reason. Without ``objects`` the topic
is not read, and bags with or without it load as before.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..io import bags
from ..io import lab_messages as lm
from ..io import messages as msg
from ..io import topics as t
from .features import CAMERA_NAMES

CACHE_VERSION = 1
STD_FLOOR = 1e-3  # no channel is ever divided by less (constant channels, e.g. an unused gripper)
SENSOR_TOLERANCE_NS = 1_000_000


@dataclass(frozen=True)
class Preprocessing:
    """What decoding produces. Part of the cache key.

    Attributes:
        cameras: camera names, a subset of CAMERA_NAMES, in the order stacked.
        image_size: (height, width) the camera images are resized to (INTER_AREA).
        tactile_size: (height, width) the GelSight map is resized to.
        tactile_lag: steps the tactile stream is delayed by (the authors' pipeline: 2; default 0).
        objects: also decode the task's object poses (the sim-only /sim/object_poses) into
            ``Episode.objects``; bags without them are skipped. In the cache key only when True, so
            the keys (and caches) of preprocessing without objects are those of before.
        tactile: decode the GelSight stream (False: ``Episode.tactile`` is empty and bags need no
            tactile topic). ``cameras`` may be empty: the state modality reads neither, and a
            physics-only recording (`vital collect --cameras none`) has neither. In the key only
            when False, like ``objects``.
    """

    cameras: tuple[str, ...] = CAMERA_NAMES
    image_size: tuple[int, int] = (240, 320)
    tactile_size: tuple[int, int] = (240, 320)
    tactile_lag: int = 0
    objects: bool = False
    tactile: bool = True

    def __post_init__(self) -> None:
        unknown = set(self.cameras) - set(CAMERA_NAMES)
        if unknown or len(set(self.cameras)) != len(self.cameras):
            raise ValueError(f"Preprocessing.cameras must be distinct names from {CAMERA_NAMES}, got {self.cameras}")
        for name in ("image_size", "tactile_size"):
            size = getattr(self, name)
            if len(size) != 2 or min(size) <= 0:
                raise ValueError(f"Preprocessing.{name} must be (height, width) > 0, got {size}")
        if self.tactile_lag < 0:
            raise ValueError(f"Preprocessing.tactile_lag must be >= 0, got {self.tactile_lag}")

    def key(self) -> str:
        options = asdict(self)
        if not self.objects:
            del options["objects"]  # keys from before the option existed stay valid
        if self.tactile:
            del options["tactile"]
        return json.dumps({"version": CACHE_VERSION, **options}, sort_keys=True)

    @classmethod
    def of(cls, config) -> Preprocessing:
        """The preprocessing named by a stage's config (its cameras, sizes and tactile lag, and its
        ``objects`` flag where the config has one; False otherwise). A policy that reads neither
        cameras nor touch (the state modality) decodes neither."""
        objects = bool(getattr(config, "objects", False))
        sensors = not objects or getattr(config, "uses_vision", True) or getattr(config, "uses_tactile", True)
        return cls(cameras=tuple(config.cameras) if sensors else (), image_size=tuple(config.image_size),
                   tactile_size=tuple(config.tactile_size), tactile_lag=config.tactile_lag,
                   objects=objects, tactile=sensors)


@dataclass
class Episode:
    """One demonstration as aligned arrays (memory-mapped from the cache)."""

    name: str
    facts: dict
    images: np.ndarray    # (T, cameras, H, W, 3) uint8
    tactile: np.ndarray   # (T, Ht, Wt, 3) float16
    state: np.ndarray     # (T, 4) float32: EE x, y, z, gripper width
    goal: np.ndarray      # (T, 4) float32: goal x, y, z, width
    from_cache: bool = field(default=False, compare=False)
    # (T, n_objects, 7) float32: x, y, z, qw, qx, qy, qz in the world frame, one row per name of
    # ``object_names`` (vital.io.topics.OBJECT_NAMES); None unless Preprocessing(objects=True)
    objects: np.ndarray | None = None
    key: str = field(default="", compare=False)  # the cache entry it was loaded from ("" if none)
    offset: int = 0  # frames trimmed off the recording's start (`trim_idle_start`)
    # encoder features by name (`vital.data.feature_cache`), frame-aligned with the arrays above
    features: dict | None = field(default=None, compare=False, repr=False)

    def __len__(self) -> int:
        return len(self.state)

    @property
    def object_names(self) -> tuple[str, ...]:
        """Names of the rows of ``objects``, from the bag's custom_data (else the task's layout)."""
        if self.objects is None:
            return ()
        if self.facts.get("objects"):
            return tuple(self.facts["objects"].split(","))
        return t.OBJECT_NAMES.get(self.facts.get("task"), ())


class BagError(Exception):
    """A bag whose contents cannot become an episode."""


# --- decoding ------------------------------------------------------------------------------------

def fit(array: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """An image or tactile map resized to (height, width) by area averaging (unchanged if it fits).
    Training data and live observations (policy_node, evaluation) both go through here."""
    if array.shape[:2] == tuple(size):
        return array
    return cv2.resize(array, (size[1], size[0]), interpolation=cv2.INTER_AREA)


def decode_bag(path: Path, prep: Preprocessing) -> dict[str, np.ndarray]:
    """Read and align one finished episode bag (no cache)."""
    tactile_topics = (t.TACTILE_STRAIN,) if prep.tactile else ()
    wanted = {t.EE_POSE, t.GRIPPER_STATES, t.GOAL_POSE, t.GOAL_WIDTH, *tactile_topics,
              *(t.camera_compressed(c) for c in prep.cameras), *((t.OBJECT_POSES,) if prep.objects else ())}
    streams: dict[str, list] = {topic: [] for topic in wanted}
    for topic, log_ns, message in bags.read_messages(path, wanted):
        streams[topic].append((log_ns, message))
    if prep.objects and not streams[t.OBJECT_POSES]:
        raise BagError(f"no object poses ({t.OBJECT_POSES}, sim-only: a real robot's bag or an older sim bag "
                       f"has none); load it without Preprocessing(objects=True)")
    for topic in (t.EE_POSE, t.GRIPPER_STATES, *tactile_topics, *(t.camera_compressed(c) for c in prep.cameras)):
        if not streams[topic]:
            raise BagError(f"no messages on {topic}")

    steps = np.array([msg.stamp_ns(m.header) for _, m in streams[t.EE_POSE]])
    if np.any(np.diff(steps) <= 0):
        order = np.argsort(steps, kind="stable")
        steps, streams[t.EE_POSE] = steps[order], [streams[t.EE_POSE][i] for i in order]
    length = len(steps)
    position = np.array([msg.pose_position(m) for _, m in streams[t.EE_POSE]])

    def at_steps(topic: str) -> list:
        """The topic's latest message stamped at or before each step."""
        stamps = np.array([msg.stamp_ns(m.header) for _, m in streams[topic]])
        order = np.argsort(stamps, kind="stable")
        index = np.searchsorted(stamps[order], steps + SENSOR_TOLERANCE_NS, side="right") - 1
        if index[0] < 0:
            raise BagError(f"{topic} has no message at or before the first step")
        return [streams[topic][order[i]][1] for i in index]

    width = np.array([float(np.sum(m.position)) for m in at_steps(t.GRIPPER_STATES)])
    state = np.concatenate([position, width[:, None]], axis=1).astype(np.float32)

    images = np.empty((length, len(prep.cameras), *prep.image_size, 3), np.uint8)
    for c, camera in enumerate(prep.cameras):
        for i, message in enumerate(at_steps(t.camera_compressed(camera))):
            images[i, c] = fit(msg.compressed_to_array(message), prep.image_size)
    tactile = np.empty((length, *(prep.tactile_size if prep.tactile else (0, 0)), 3), np.float16)
    for i, message in enumerate(at_steps(t.TACTILE_STRAIN) if prep.tactile else ()):
        tactile[i] = fit(msg.image_to_array(message), prep.tactile_size)
    if prep.tactile_lag:
        tactile = tactile[np.maximum(np.arange(length) - prep.tactile_lag, 0)]

    arrays = {"images": images, "tactile": tactile, "state": state, "goal": _goals(streams, steps, state)}
    if prep.objects:
        poses = [msg.pose_array_to_array(m) for m in at_steps(t.OBJECT_POSES)]
        facts = bags.read_facts(path)
        names = facts["objects"].split(",") if facts.get("objects") else t.OBJECT_NAMES.get(facts.get("task"), ())
        counts = sorted({len(p) for p in poses})
        if len(counts) != 1 or not counts[0] or (names and counts[0] != len(names)):
            raise BagError(f"{t.OBJECT_POSES} messages hold {counts} poses: expected {len(names) or 'the same number'}"
                           f" in each ({','.join(names) or 'no names recorded'})")
        arrays["objects"] = np.stack(poses).astype(np.float32)
    return arrays


def _goals(streams: dict, steps: np.ndarray, state: np.ndarray) -> np.ndarray:
    """Goal of each step: the latest goal pose and the latest width goal stamped before the next step
    (each holds until a newer one; before the first the arm holds where it is)."""
    goal = state.copy()
    next_step = np.append(steps[1:], np.iinfo(np.int64).max)
    for topic, columns, value in ((t.GOAL_POSE, slice(0, 3), msg.pose_position),
                                  (t.GOAL_WIDTH, slice(3, 4), lm.width_from_goal)):
        if not streams[topic]:
            continue
        stamps = np.array([msg.stamp_ns(m.header) for _, m in streams[topic]])
        order = np.argsort(stamps, kind="stable")
        index = np.searchsorted(stamps[order], next_step, side="left") - 1
        values = np.array([value(streams[topic][i][1]) for i in order]).reshape(len(order), -1)
        sent = index >= 0
        goal[sent, columns] = values[index[sent]]
    return goal.astype(np.float32)


# --- cache ---------------------------------------------------------------------------------------

def default_cache_dir() -> Path:
    return Path(os.environ.get("VITAL_CACHE", Path.home() / ".cache" / "vital")) / "episodes"


def cache_key(path: Path, prep: Preprocessing) -> str:
    digest = hashlib.blake2b(prep.key().encode(), digest_size=16)
    for file in sorted(Path(path).iterdir()):
        if file.suffix in (".mcap", ".yaml"):
            with open(file, "rb") as f:
                while chunk := f.read(1 << 22):
                    digest.update(chunk)
    return digest.hexdigest()


ARRAYS = ("images", "tactile", "state", "goal")


def _arrays(prep: Preprocessing) -> tuple[str, ...]:
    return (*ARRAYS, "objects") if prep.objects else ARRAYS


class CacheUnwritable(OSError):
    """A cache entry could not be stored (a full or read-only cache folder): the work stops, since
    every episode after it would fail the same way; the bags are not at fault."""

    def __str__(self) -> str:  # the text alone, without "[Errno 28]"
        return str(self.args[-1])


PARTIAL = re.compile(r".+\.tmp\d+")  # a partial entry's name: <entry>.tmp<pid of its writer>


def partial_entry(folder: Path) -> Path:
    """The folder this process writes the cache entry ``folder`` into before renaming it (`PARTIAL`)."""
    return folder.with_name(f"{folder.name}.tmp{os.getpid()}")


def store_entry(folder: Path, arrays: dict[str, np.ndarray], done: dict) -> None:
    """Write a cache entry atomically: the arrays as .npy files and a "done" file holding ``done``
    (JSON), in a temporary folder renamed to ``folder``; readers trust only folders with "done".
    CacheUnwritable if the folder's disk is full or read-only (the partial entry is removed)."""
    tmp = partial_entry(folder)
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        tmp.mkdir(parents=True)
        for name, array in arrays.items():
            np.save(tmp / f"{name}.npy", array)
        (tmp / "done").write_text(json.dumps(done))
    except OSError as error:
        shutil.rmtree(tmp, ignore_errors=True)
        text = (f"cache folder {folder.parent} cannot take {folder.name}: {error.strerror or error} (free space there, "
                f"or give another with --cache or $VITAL_CACHE)")
        raise (CacheUnwritable(error.errno, text) if error.errno else CacheUnwritable(text)) from None
    try:
        tmp.rename(folder)
    except OSError:  # another process (a DDP rank) finished the same entry first
        if not (folder / "done").is_file():
            raise
        shutil.rmtree(tmp)


def cache_limit() -> int:
    """Bytes each cache folder (episodes/, features/) may keep: $VITAL_CACHE_GB GiB, default 20."""
    text = os.environ.get("VITAL_CACHE_GB", "20")
    try:
        gib = float(text)
    except ValueError:
        raise ValueError(f"VITAL_CACHE_GB={text!r} is not a number of GiB") from None
    if not gib > 0:
        raise ValueError(f"VITAL_CACHE_GB={text!r} must be above 0")
    return int(gib * 2**30)


def mark_used(folder: Path) -> None:
    """Stamp a cache entry as just used: `prune_cache` removes the least recently used first."""
    try:
        os.utime(folder / "done")
    except OSError:  # a read-only cache is used as it is
        pass


STALE_PARTIAL_S = 3600  # a partial entry (`PARTIAL`) this old was left by a killed writer


def prune_cache(root: Path, keep: set[str], limit: int | None = None, log=None) -> list[str]:
    """Remove the least recently used entries of the cache folder ``root`` until it holds at most
    ``limit`` bytes (default `cache_limit`), never one named in ``keep`` (those the caller uses), and
    partial entries left by killed writers; returns the names removed. Without it the cache grows with
    every new set of demos or encoders until the disk is full (47 GiB of features by session 28)."""
    limit = cache_limit() if limit is None else limit
    entries, partials, removed, now = [], [], [], time.time()
    for folder in (sorted(root.iterdir()) if root.is_dir() else ()):
        try:
            if PARTIAL.fullmatch(folder.name):
                if now - folder.stat().st_mtime > STALE_PARTIAL_S:
                    shutil.rmtree(folder, ignore_errors=True)
                    partials.append(folder.name)
                continue
            used = (folder / "done").stat().st_mtime
            size = sum(file.stat().st_size for file in folder.iterdir())
        except OSError:  # not an entry, or removed by another process meanwhile
            continue
        entries.append((used, size, folder))
    total = sum(size for _, size, _ in entries)
    for _, size, folder in sorted(entries, key=lambda entry: entry[0]):
        if total <= limit:
            break
        if folder.name in keep:
            continue
        shutil.rmtree(folder, ignore_errors=True)
        total -= size
        removed.append(folder.name)
    if log is not None and partials:
        log(f"cache: removed {len(partials)} partial entries of {root} left by killed writers")
    if log is not None and removed:
        log(f"cache: removed {len(removed)} least recently used entries of {root} to keep it under "
            f"{limit / 2**30:.3g} GiB ($VITAL_CACHE_GB)")
    return [*partials, *removed]


def load_episode(path: Path, prep: Preprocessing, cache_dir: Path | None = None) -> Episode:
    """One episode, decoded on first use and memory-mapped from the cache afterwards."""
    path = Path(path)
    facts = bags.read_facts(path)
    folder = (cache_dir or default_cache_dir()) / cache_key(path, prep)
    from_cache = (folder / "done").is_file()
    if not from_cache:
        arrays = decode_bag(path, prep)
        store_entry(folder, {name: arrays[name] for name in _arrays(prep)},
                    {"bag": str(path), "preprocessing": json.loads(prep.key())})
    else:
        mark_used(folder)
    arrays = {name: np.load(folder / f"{name}.npy", mmap_mode="r") for name in _arrays(prep)}
    return Episode(name=str(path), facts=facts, from_cache=from_cache, key=folder.name, **arrays)


def load_episodes(root: Path, prep: Preprocessing, cache_dir: Path | None = None,
                  min_length: int = 1, successful_only: bool = True) -> list[Episode]:
    """Every finished episode bag under ``root`` (sorted by path). Bags that cannot be read,
    unfinished ones and (with ``successful_only``) failed demonstrations are skipped with one line
    each on stderr."""
    found = bags.scan(Path(root))
    for path in found["unfinished"]:
        print(f"skipping {path}: unfinished bag (no metadata.yaml; `vital bags --recover` may salvage it)",
              file=sys.stderr)
    episodes = []
    for path in found["finished"]:
        try:
            episode = load_episode(path, prep, cache_dir)
        except CacheUnwritable:  # not the bag's fault, and every bag after it would fail alike
            raise
        except Exception as error:  # noqa: BLE001 - any unreadable bag is skipped, named, and the rest load
            print(f"skipping {path}: {type(error).__name__}: {error}".splitlines()[0], file=sys.stderr)
            continue
        if successful_only and str(episode.facts.get("success", "true")).lower() == "false":
            print(f"skipping {path}: the demonstration failed ({episode.facts.get('reason', 'no reason recorded')})",
                  file=sys.stderr)
            continue
        if len(episode) < min_length:
            print(f"skipping {path}: {len(episode)} steps, fewer than the {min_length} needed", file=sys.stderr)
            continue
        episodes.append(episode)
    if not episodes:
        raise ValueError(f"no usable episode bags under {root}")
    prune_cache(cache_dir or default_cache_dir(), keep={episode.key for episode in episodes},
                log=lambda line: print(line, file=sys.stderr))
    return episodes


IDLE_TOLERANCE = 1e-3  # m: a goal (position and width) within this of the first is still waiting


def trim_idle_start(episode: Episode, keep: int) -> Episode:
    """The episode without its leading idle frames beyond ``keep``: frames where the goal has not yet
    left the first one (the operator waiting before starting), which teach a policy only to wait."""
    moved = np.abs(np.asarray(episode.goal) - np.asarray(episode.goal[0])).max(axis=1) > IDLE_TOLERANCE
    first_move = int(np.argmax(moved)) if moved.any() else 0
    start = max(first_move - keep, 0)
    if start == 0:
        return episode
    arrays = {name: getattr(episode, name)[start:] for name in (*ARRAYS, "objects")
              if getattr(episode, name) is not None}
    features = {name: value[start:] for name, value in episode.features.items()} if episode.features else None
    return Episode(name=episode.name, facts=episode.facts, from_cache=episode.from_cache, key=episode.key,
                   offset=episode.offset + start, features=features, **arrays)


# --- splits and statistics -----------------------------------------------------------------------

def split_episodes(episodes: list[Episode], val_fraction: float = 0.2, seed: int = 0):
    """(train, validation) by episode, deterministic in ``seed``; at least one of each when possible."""
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    order = np.random.default_rng(seed).permutation(len(episodes))
    n_val = int(round(val_fraction * len(episodes)))
    if val_fraction > 0 and len(episodes) >= 2:
        n_val = min(max(n_val, 1), len(episodes) - 1)
    val = sorted(order[:n_val].tolist())
    train = sorted(order[n_val:].tolist())
    return [episodes[i] for i in train], [episodes[i] for i in val]


def normalisation_stats(episodes: list[Episode], max_frames: int = 2000, seed: int = 0) -> dict[str, dict]:
    """Per-channel mean and std (floored at STD_FLOOR) of images (0..1), tactile, state and goal;
    images and tactile maps from up to ``max_frames`` random frames, accumulated a chunk at a time
    (2000 frames of six 240 x 320 cameras would take 11 GB as one float array)."""
    rng = np.random.default_rng(seed)
    frames = [(e, i) for e in episodes for i in range(len(e))]
    picks = [frames[k] for k in rng.choice(len(frames), min(max_frames, len(frames)), replace=False)]
    chunks = [picks[k:k + 64] for k in range(0, len(picks), 64)]
    images = (np.stack([e.images[i] for e, i in chunk]) for chunk in chunks)
    tactile = (np.stack([e.tactile[i] for e, i in chunk]) for chunk in chunks)
    stats = {}
    if episodes[0].images.shape[1]:  # loaded with cameras (the state modality reads none)
        stats["image"] = channel_stats(images, scale=1 / 255.0)
    if episodes[0].tactile.size:  # loaded with the GelSight
        stats["tactile"] = channel_stats(tactile)
    stats["state"] = channel_stats([np.concatenate([e.state for e in episodes])])
    stats["goal"] = channel_stats([np.concatenate([e.goal for e in episodes])])
    if all(e.objects is not None for e in episodes):  # loaded with Preprocessing(objects=True)
        stats["objects"] = channel_stats([np.concatenate([e.objects.reshape(len(e), -1) for e in episodes])])
    return stats


def channel_stats(arrays, scale: float = 1.0) -> dict[str, list[float]]:
    """Mean and std over every axis but the last of a stream of arrays, summed in float64."""
    count, total, squares = 0, 0.0, 0.0
    for array in arrays:
        x = array.reshape(-1, array.shape[-1]).astype(np.float64) * scale
        count, total, squares = count + len(x), total + x.sum(axis=0), squares + np.square(x).sum(axis=0)
    mean = total / count
    std = np.sqrt(np.maximum(squares / count - mean ** 2, 0.0))
    return {"mean": mean.astype(np.float32).tolist(), "std": np.maximum(std, STD_FLOOR).astype(np.float32).tolist()}


def sample_timesteps(length: int, n: int, dt_min: int, rng: np.random.Generator, name: str = "episode") -> np.ndarray:
    """``n`` random sorted timesteps of an episode of ``length`` steps, each pair at least
    ``dt_min`` apart; ValueError naming the episode if it is too short for that."""
    span = length - (n - 1) * dt_min
    if n < 1 or dt_min < 0:
        raise ValueError(f"need n >= 1 and dt_min >= 0, got n={n}, dt_min={dt_min}")
    if span < 1:
        raise ValueError(f"{name} has {length} steps: {n} samples at least {dt_min} apart need "
                         f"{(n - 1) * dt_min + 1}")
    # n values in [0, span) sorted with repetition, then spread by dt_min: gaps >= dt_min
    base = np.sort(rng.integers(0, span, n))
    return base + dt_min * np.arange(n)

