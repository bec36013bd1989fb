"""The LeRobotDataset v3.0 format: layout, features, statistics, and a validator.

What a folder must hold for LeRobot (``codebase_version`` "v3.0") to load it, after LeRobot's own
source (datasets/utils.py, dataset_metadata.py, dataset_writer.py, compute_stats.py, video_utils.py):

    meta/info.json                              fps, features (dtype, shape, names), totals, path templates
    meta/stats.json                             per feature: min, max, mean, std, count, q01 q10 q50 q90 q99
    meta/tasks.parquet                          task_index by task string (a pandas index named "task")
    meta/episodes/chunk-000/file-000.parquet    one row per episode: length, where its rows and frames are
    data/chunk-000/file-000.parquet             one row per frame: the non-video features
    videos/<camera key>/chunk-000/file-000.mp4  each camera's frames, episodes end to end

Files start anew once one would pass its size limit (100 MB data, 200 MB video); an episode is
never split, and each stream (data, episode metadata, each camera) counts its own files.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from . import video

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000
DATA_FILE_SIZE_MB = 100
VIDEO_FILE_SIZE_MB = 200
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
INFO_PATH, STATS_PATH, TASKS_PATH = "meta/info.json", "meta/stats.json", "meta/tasks.parquet"
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
STAT_NAMES = ("min", "max", "mean", "std", "count", *(f"q{round(q * 100):02d}" for q in QUANTILES))
TIMESTAMP_TOLERANCE_S = 1e-4  # LeRobot's: a decoded frame farther than this from its timestamp is an error

#: added to every dataset's features, last (LeRobot's DEFAULT_FEATURES)
DEFAULT_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
IMAGE_NAMES = ["height", "width", "channels"]


def next_file(chunk: int, file: int) -> tuple[int, int]:
    """The (chunk, file) after this one (`update_chunk_file_indices`)."""
    return (chunk + 1, 0) if file == CHUNKS_SIZE - 1 else (chunk, file + 1)


def is_video(feature: dict) -> bool:
    return feature["dtype"] == "video"


# --- statistics -------------------------------------------------------------------------------

def sample_indices(length: int) -> np.ndarray:
    """The frames of an episode that image statistics are computed from (`sample_indices`)."""
    k = length if length < 100 else max(100, min(int(length ** 0.75), 10_000))
    return np.round(np.linspace(0, length - 1, k)).astype(int)


def downsample(frames: np.ndarray) -> np.ndarray:
    """(N, H, W, C) frames at every f-th pixel when either side is 300 px or more (`auto_downsample_height_width`)."""
    h, w = frames.shape[1:3]
    if max(h, w) < 300:
        return frames
    f = int(w / 150) if w > h else int(h / 150)
    return frames[:, ::f, ::f]


def _stats(values: np.ndarray, count: int) -> dict[str, np.ndarray]:
    """min, max, mean, std (population), count, quantiles over axis 0 of (N, D) values."""
    values = values.astype(np.float64, copy=False)
    out = {"min": values.min(0), "max": values.max(0), "mean": values.mean(0), "std": values.std(0),
           "count": np.array([count], dtype=np.int64)}
    for name, value in zip(STAT_NAMES[5:], np.quantile(values, QUANTILES, axis=0)):  # one partition for all
        out[name] = value
    return out


def vector_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """Statistics of a (N,) or (N, D) feature: each of shape (D,) ((1,) for a scalar)."""
    values = np.asarray(values)
    return _stats(values.reshape(len(values), -1), len(values))


def array_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """Statistics of an (N, ..., K) array feature over everything but its last axis: shape (K,),
    count N (`RunningQuantileStats` on the array reshaped to (-1, K))."""
    values = np.asarray(values)
    return {**_stats(values.reshape(-1, values.shape[-1]), len(values)), "count": np.array([len(values)])}


def image_stats(frames: np.ndarray) -> dict[str, np.ndarray]:
    """Statistics of an episode's (T, H, W, 3) uint8 frames, per channel in [0, 1]: shape (3, 1, 1),
    from the sampled frames (`compute_episode_stats`)."""
    sampled = downsample(frames[sample_indices(len(frames))]).astype(np.float64) / 255.0
    stats = _stats(sampled.reshape(-1, sampled.shape[-1]), len(sampled))
    return {name: (value if name == "count" else value.reshape(-1, 1, 1)) for name, value in stats.items()}


def aggregate(per_episode: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """One feature's statistics over episodes (`aggregate_feature_stats` of LeRobot's releases:
    quantiles as the count-weighted mean of the episodes')."""
    counts = np.array([s["count"][0] for s in per_episode], dtype=np.float64)
    weights = (counts / counts.sum()).reshape(-1, *([1] * per_episode[0]["mean"].ndim))
    means = np.stack([s["mean"] for s in per_episode])
    mean = (means * weights).sum(0)
    variance = ((np.stack([s["std"] for s in per_episode]) ** 2 + (means - mean) ** 2) * weights).sum(0)
    out = {"min": np.min([s["min"] for s in per_episode], axis=0), "max": np.max([s["max"] for s in per_episode], axis=0),
           "mean": mean, "std": np.sqrt(variance), "count": np.array([int(counts.sum())])}
    for name in STAT_NAMES[5:]:
        if all(name in s for s in per_episode):
            out[name] = (np.stack([s[name] for s in per_episode]) * weights).sum(0)
    return out


def to_json(stats: dict[str, dict[str, np.ndarray]]) -> dict:
    return {feature: {name: np.asarray(value).tolist() for name, value in values.items()}
            for feature, values in stats.items()}


# --- parquet ----------------------------------------------------------------------------------

def arrow_column(values: np.ndarray, feature: dict):
    """A feature's values (one per frame) as the Arrow column LeRobot writes: a scalar column for
    shape (1,), a fixed-size list for a vector, nested lists for an array."""
    import pyarrow as pa

    values = np.ascontiguousarray(values, dtype=feature["dtype"])
    shape = feature["shape"]
    if list(shape) == [1]:
        return pa.array(values.reshape(-1))
    flat = pa.array(values.reshape(-1))
    if len(shape) == 1:
        return pa.FixedSizeListArray.from_arrays(flat, shape[0])
    column = flat
    for size in reversed(shape):  # innermost first: lists of the last axis, then of those, ...
        column = pa.ListArray.from_arrays(pa.array(np.arange(0, len(column) + 1, size, dtype=np.int32)), column)
    return column


def hf_feature(feature: dict) -> dict:
    """The Hugging Face `datasets` type of a feature, for the parquet schema's "huggingface" metadata."""
    dtype, shape = feature["dtype"], feature["shape"]
    if list(shape) == [1]:
        return {"dtype": dtype, "_type": "Value"}
    if len(shape) == 1:
        return {"feature": {"dtype": dtype, "_type": "Value"}, "length": shape[0], "_type": "List"}
    return {"shape": list(shape), "dtype": dtype, "_type": f"Array{len(shape)}D"}


def data_schema_metadata(features: dict) -> dict[bytes, bytes]:
    columns = {name: hf_feature(f) for name, f in features.items() if not is_video(f)}
    return {b"huggingface": json.dumps({"info": {"features": columns}}).encode()}


def array_from_column(column, feature: dict) -> np.ndarray:
    """A data parquet column back as a (rows, *shape) array of the feature's dtype."""
    import pyarrow as pa

    column = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    shape = [s for s in feature["shape"]]
    while pa.types.is_list(column.type) or pa.types.is_fixed_size_list(column.type) \
            or pa.types.is_large_list(column.type):
        column = column.flatten()
    values = column.to_numpy(zero_copy_only=False).astype(feature["dtype"], copy=False)
    return values.reshape(-1) if shape == [1] else values.reshape(-1, *shape)


def write_tasks(path: Path, tasks: list[str]) -> None:
    """meta/tasks.parquet as LeRobot writes it: task_index by a pandas index named "task"."""
    import pandas as pd

    pd.DataFrame({"task_index": np.arange(len(tasks), dtype=np.int64)},
                 index=pd.Index(tasks, name="task")).to_parquet(path)


def read_tasks(path: Path) -> list[str]:
    """The task strings of meta/tasks.parquet in task_index order."""
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    name = "task" if "task" in table.column_names else "__index_level_0__"
    order = np.argsort(table.column("task_index").to_numpy())
    return [table.column(name)[int(i)].as_py() for i in order]


# --- validation -------------------------------------------------------------------------------

def _problem(problems: list[str], where: str, text: str) -> None:
    problems.append(f"{where}: {text}")


def validate(root: Path, decode_videos: bool = True) -> list[str]:
    """Every way the folder departs from the v3.0 layout, one line each naming the file ([] if none):
    info.json's keys and totals, the features of the data files, each episode's rows, indices and
    tasks, each video's frames and timestamps (``decode_videos``: frame counts from the files
    themselves), the statistics' keys and shapes."""
    import pyarrow.parquet as pq

    root = Path(root)
    problems: list[str] = []
    info_path = root / INFO_PATH
    if not info_path.is_file():
        return [f"{info_path}: missing"]
    try:
        info = json.loads(info_path.read_text())
    except json.JSONDecodeError as error:
        return [f"{info_path}: not JSON ({error})"]
    required = ("codebase_version", "robot_type", "total_episodes", "total_frames", "total_tasks", "chunks_size",
                "data_files_size_in_mb", "video_files_size_in_mb", "fps", "splits", "data_path", "video_path",
                "features")
    for key in required:
        if key not in info:
            _problem(problems, INFO_PATH, f"no {key!r}")
    if problems:
        return problems
    if info["codebase_version"] != CODEBASE_VERSION:
        _problem(problems, INFO_PATH, f"codebase_version {info['codebase_version']!r}, not {CODEBASE_VERSION!r}")
    for key in ("total_videos", "total_chunks"):
        if key in info:
            _problem(problems, INFO_PATH, f"{key!r} is v2.1's, not v3.0's")
    if not isinstance(info["fps"], int) or info["fps"] <= 0:
        _problem(problems, INFO_PATH, f"fps must be a positive integer, got {info['fps']!r}")
    features = info["features"]
    for name, feature in DEFAULT_FEATURES.items():
        if features.get(name, {}).get("dtype") != feature["dtype"]:
            _problem(problems, INFO_PATH, f"default feature {name!r} missing or not {feature['dtype']}")
    videos = [name for name, f in features.items() if is_video(f)]
    for name, feature in features.items():
        if "/" in name:
            _problem(problems, INFO_PATH, f"feature name {name!r} has a '/'")
        if feature["dtype"] in ("video", "image") and (len(feature["shape"]) != 3 or
                                                        list(feature.get("names") or []) != IMAGE_NAMES):
            _problem(problems, INFO_PATH, f"{name}: a camera's shape is [height, width, channels] with those names")
    if (info["video_path"] is None) != (not videos):
        _problem(problems, INFO_PATH, "video_path must be set exactly when there are video features")
    episodes_n, frames_n = info["total_episodes"], info["total_frames"]
    if info["splits"] != {"train": f"0:{episodes_n}"}:
        _problem(problems, INFO_PATH, f"splits {info['splits']} is not {{'train': '0:{episodes_n}'}}")

    # tasks
    tasks: list[str] = []
    if not (root / TASKS_PATH).is_file():
        _problem(problems, TASKS_PATH, "missing")
    else:
        table = pq.read_table(root / TASKS_PATH)
        pandas_meta = json.loads((table.schema.metadata or {}).get(b"pandas", b"{}"))
        if pandas_meta.get("index_columns") != ["task"]:
            _problem(problems, TASKS_PATH, "the task strings must be the pandas index named 'task'")
        tasks = read_tasks(root / TASKS_PATH)
        if sorted(table.column("task_index").to_pylist()) != list(range(len(tasks))):
            _problem(problems, TASKS_PATH, "task_index must run 0..n-1")
        if len(tasks) != info["total_tasks"]:
            _problem(problems, TASKS_PATH, f"{len(tasks)} tasks, info.json says {info['total_tasks']}")

    # episodes
    episode_files = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    if not episode_files:
        _problem(problems, "meta/episodes", "no episode files")
        return problems
    schemas = {f: pq.read_schema(f) for f in episode_files}
    if len({str(s) for s in schemas.values()}) > 1:
        _problem(problems, "meta/episodes", "the episode files' schemas differ")
    episodes = [row for f in episode_files for row in pq.read_table(f).to_pylist()]
    needed = ["episode_index", "tasks", "length", "data/chunk_index", "data/file_index", "dataset_from_index",
              "dataset_to_index", "meta/episodes/chunk_index", "meta/episodes/file_index"]
    needed += [f"videos/{v}/{k}" for v in videos for k in ("chunk_index", "file_index", "from_timestamp", "to_timestamp")]
    missing = [c for c in needed if c not in schemas[episode_files[0]].names]
    if missing:
        _problem(problems, "meta/episodes", f"columns missing: {', '.join(missing)}")
        return problems
    if [e["episode_index"] for e in episodes] != list(range(episodes_n)):
        _problem(problems, "meta/episodes", f"rows must be episodes 0..{episodes_n - 1} in file order")
    if sum(e["length"] for e in episodes) != frames_n:
        _problem(problems, "meta/episodes", f"lengths add up to {sum(e['length'] for e in episodes)}, "
                                            f"info.json says {frames_n} frames")
    expected_from = 0
    for e in episodes:
        where = f"meta/episodes: episode {e['episode_index']}"
        if e["dataset_from_index"] != expected_from or e["dataset_to_index"] - e["dataset_from_index"] != e["length"]:
            _problem(problems, where, f"rows [{e['dataset_from_index']}, {e['dataset_to_index']}) do not follow on "
                                      f"from {expected_from} with its length {e['length']}")
        expected_from = e["dataset_to_index"]
        if not set(e["tasks"]) <= set(tasks):
            _problem(problems, where, f"tasks {e['tasks']} not in {TASKS_PATH}")
        own_file = root / EPISODES_PATH.format(chunk_index=e["meta/episodes/chunk_index"],
                                               file_index=e["meta/episodes/file_index"])
        if own_file not in schemas:
            _problem(problems, where, f"meta/episodes/chunk_index, file_index name {own_file}, which is not there")

    # data
    data_files = sorted((root / "data").glob("*/*.parquet"))
    columns = [name for name, f in features.items() if not is_video(f)]
    rows: dict[int, list[int]] = {}
    index_seen: list[np.ndarray] = []
    for f in data_files:
        table = pq.read_table(f)
        where = str(f.relative_to(root))
        if table.column_names != columns:
            _problem(problems, where, f"columns {table.column_names}, info.json's non-video features are {columns}")
            continue
        for name in columns:
            if name in DEFAULT_FEATURES:
                continue
            try:
                values = array_from_column(table.column(name), features[name])
            except ValueError as error:
                _problem(problems, where, f"{name}: not of shape {features[name]['shape']} ({error})")
                continue
            if len(values) != table.num_rows:
                _problem(problems, where, f"{name}: {len(values)} values for {table.num_rows} rows")
        episode_index = table.column("episode_index").to_numpy()
        frame_index = table.column("frame_index").to_numpy()
        timestamp = table.column("timestamp").to_numpy()
        if "task_index" in table.column_names and len(tasks) and table.column("task_index").to_numpy().max() >= len(tasks):
            _problem(problems, where, "task_index beyond the tasks")
        index_seen.append(table.column("index").to_numpy())
        for ep in np.unique(episode_index):
            mask = episode_index == ep
            rows.setdefault(int(ep), []).append(int(mask.sum()))
            if not np.array_equal(frame_index[mask], np.arange(mask.sum())):
                _problem(problems, where, f"episode {ep}: frame_index is not 0..{mask.sum() - 1}")
            if not np.allclose(timestamp[mask], frame_index[mask] / info["fps"], atol=TIMESTAMP_TOLERANCE_S):
                _problem(problems, where, f"episode {ep}: timestamps are not frame_index / fps")
    if index_seen and not np.array_equal(np.concatenate(index_seen), np.arange(frames_n)):
        _problem(problems, "data", f"index does not run 0..{frames_n - 1} through the files in order")
    for e in episodes:
        where = f"episode {e['episode_index']}"
        if len(rows.get(e["episode_index"], [])) != 1:
            _problem(problems, where, f"its rows lie in {len(rows.get(e['episode_index'], []))} data files, not 1")
        elif rows[e["episode_index"]][0] != e["length"]:
            _problem(problems, where, f"{rows[e['episode_index']][0]} rows, its length says {e['length']}")
        data_file = root / info["data_path"].format(chunk_index=e["data/chunk_index"], file_index=e["data/file_index"])
        if not data_file.is_file():
            _problem(problems, where, f"its data file {data_file.relative_to(root)} is not there")

    # videos
    fps = info["fps"]
    for key in videos:
        by_file: dict[Path, list[dict]] = {}
        for e in episodes:
            path = root / info["video_path"].format(video_key=key, chunk_index=e[f"videos/{key}/chunk_index"],
                                                    file_index=e[f"videos/{key}/file_index"])
            by_file.setdefault(path, []).append(e)
        for path, in_file in by_file.items():
            where = str(path.relative_to(root))
            if not path.is_file():
                _problem(problems, where, "missing")
                continue
            end = 0.0
            for e in in_file:
                start, stop = e[f"videos/{key}/from_timestamp"], e[f"videos/{key}/to_timestamp"]
                if abs(start - end) > TIMESTAMP_TOLERANCE_S or abs((stop - start) - e["length"] / fps) > 1.5 / fps:
                    _problem(problems, where, f"episode {e['episode_index']}: [{start:.4f}, {stop:.4f}) s does not "
                                              f"follow {end:.4f} s with {e['length']} frames at {fps} fps")
                end = stop
            if decode_videos:
                probed = video.probe(path)
                frames = sum(e["length"] for e in in_file)
                times = video.frame_times(path)
                if len(times) != frames:
                    _problem(problems, where, f"{len(times)} frames, its episodes have {frames}")
                elif np.abs(times - np.arange(frames) / fps).max() > TIMESTAMP_TOLERANCE_S:
                    worst = int(np.abs(times - np.arange(frames) / fps).argmax())
                    _problem(problems, where, f"frame {worst} at {times[worst]:.5f} s, not {worst / fps:.5f} s "
                                              f"(LeRobot reads frame i of the file at i / fps)")
                shape = features[key]["shape"]
                if [probed["height"], probed["width"]] != list(shape[:2]):
                    _problem(problems, where, f"{probed['height']} x {probed['width']}, the feature says {shape[:2]}")
                if abs(probed["fps"] - fps) > 1e-3:
                    _problem(problems, where, f"{probed['fps']} fps, info.json says {fps}")
                for name, value in (("video.codec", probed["codec"]), ("video.pix_fmt", probed["pix_fmt"])):
                    stated = features[key].get("info", {}).get(name)
                    if stated is not None and stated != value:
                        _problem(problems, where, f"{name} {value!r}, info.json says {stated!r}")

    # statistics
    if not (root / STATS_PATH).is_file():
        _problem(problems, STATS_PATH, "missing")
    else:
        stats = json.loads((root / STATS_PATH).read_text())
        for name, feature in features.items():
            if feature["dtype"] == "string":
                continue
            if name not in stats:
                _problem(problems, STATS_PATH, f"no statistics of {name}")
                continue
            for stat in STAT_NAMES[:5]:
                if stat not in stats[name]:
                    _problem(problems, STATS_PATH, f"{name}: no {stat}")
            expected = [3, 1, 1] if feature["dtype"] in ("video", "image") else [feature["shape"][-1]]
            for stat, value in stats[name].items():
                got = list(np.shape(value))
                if stat != "count" and got != expected:
                    _problem(problems, STATS_PATH, f"{name}/{stat}: shape {got}, expected {expected}")
            if np.shape(stats[name].get("count", [0])) != (1,):
                _problem(problems, STATS_PATH, f"{name}/count must be a one-element list")
    return problems
