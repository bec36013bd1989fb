"""`vital export lerobot`: episode bags -> a LeRobotDataset v3.0 folder.

    export_lerobot("bags/usb_plug", "datasets/usb_plug")

Per frame (a 10 Hz step, or every k-th for ``fps`` = 10 / k): ``observation.state`` (EE x, y, z and
gripper width, m), ``action`` (the goal of that step: x, y, z, width, m), ``observation.tactile``
(the GelSight strain map, (H, W, 3) float32: depth, strain x, strain y in px) and one
``observation.images.<camera>`` video per camera, all at the bag's own resolution. Each episode's
task, seed, gel pad, operator, outcome and source bag are columns ``vital/...`` of its row in
meta/episodes. Only successful, complete episodes unless ``all_episodes``; the others are named.
"""

from __future__ import annotations

import json
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np
from tqdm import tqdm

from sim_bridge import LabConfig

from ..data.dataset import Preprocessing, decode_bag
from ..data.features import CAMERA_NAMES
from ..io import bags
from ..io import messages as msg
from ..io import topics as t
from ..io.files import writable_folder
from . import lerobot as fmt
from . import video

CONTROL_HZ = LabConfig.control_hz  # the recordings' rate: a frame per step
ROBOT_TYPE = "franka_panda"
STATE_NAMES = ["ee.x", "ee.y", "ee.z", "gripper.width"]
ACTION_NAMES = ["goal.x", "goal.y", "goal.z", "goal.width"]
TACTILE_KEY = "observation.tactile"
TACTILE_CHANNELS = ["depth_px", "strain_x_px", "strain_y_px"]
#: the task string of each of our tasks in meta/tasks.parquet (LeRobot's tasks are instructions)
INSTRUCTIONS = {
    "usb_plug": "insert the USB plug into its socket",
    "rect_stack": "stand the rectangular block on the other one",
    "cube_stack": "stack the cube on the other cube",
}
FACT_COLUMNS = ("task", "seed", "pad", "operator", "success", "reason")


def camera_key(camera: str) -> str:
    return f"observation.images.{camera}"


def recorded_sensors(path: Path) -> tuple[tuple[str, ...], tuple[int, int] | None, tuple[int, int] | None]:
    """The cameras a bag holds and its image and tactile sizes (from their first messages)."""
    present = {entry["topic_metadata"]["name"] for entry in bags.read_metadata(path)["topics_with_message_count"]
               if entry["message_count"]}
    cameras = tuple(c for c in CAMERA_NAMES if t.camera_compressed(c) in present)
    wanted = {t.camera_compressed(c) for c in cameras[:1]} | ({t.TACTILE_STRAIN} & present)
    sizes: dict[str, tuple[int, int]] = {}
    for topic, _, message in bags.read_messages(path, wanted):
        if topic not in sizes:
            array = msg.compressed_to_array(message) if topic != t.TACTILE_STRAIN else msg.image_to_array(message)
            sizes[topic] = array.shape[:2]
        if len(sizes) == len(wanted):
            break
    image = sizes.get(t.camera_compressed(cameras[0])) if cameras else None
    return cameras, image, sizes.get(t.TACTILE_STRAIN)


def features_for(cameras, image_size, tactile_size, video_info: dict | None = None) -> dict:
    features = {
        "observation.state": {"dtype": "float32", "shape": [4], "names": STATE_NAMES},
        "action": {"dtype": "float32", "shape": [4], "names": ACTION_NAMES},
    }
    if tactile_size:
        features[TACTILE_KEY] = {"dtype": "float32", "shape": [*tactile_size, 3], "names": fmt.IMAGE_NAMES,
                                 "info": {"channels": TACTILE_CHANNELS, "sensor": "GelSight Mini (simulated)"}}
    for camera in cameras:
        features[camera_key(camera)] = {"dtype": "video", "shape": [*image_size, 3], "names": fmt.IMAGE_NAMES,
                                        **({"info": video_info[camera]} if video_info else {})}
    return {**features, **fmt.DEFAULT_FEATURES}


class _FileSeries:
    """The (chunk, file) a stream writes to, moved on when the next episode would pass the size limit."""

    def __init__(self, limit_mb: float) -> None:
        self.limit_mb, self.chunk, self.file = limit_mb, 0, 0
        self.frames = 0  # in the current file
        self.size_mb = 0.0

    def place(self, frames: int, size_mb: float | None = None) -> bool:
        """Make room for an episode of ``frames`` (of ``size_mb`` if known, else estimated from the
        file so far); True if it starts a new file."""
        if self.frames:
            estimate = size_mb if size_mb is not None else self.size_mb / self.frames * frames
            if self.size_mb + estimate >= self.limit_mb:
                self.chunk, self.file = fmt.next_file(self.chunk, self.file)
                self.frames, self.size_mb = 0, 0.0
                return True
        return False


def export_lerobot(bags_root: Path, out: Path, fps: int = CONTROL_HZ, video_codec: str = "libsvtav1",
                   all_episodes: bool = False, progress: bool = True) -> dict:
    """Write the finished episodes under ``bags_root`` to a new LeRobotDataset v3.0 folder ``out``;
    a summary (episodes, frames, skipped with their reasons, the folder's size)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    if fps <= 0 or CONTROL_HZ % fps:
        raise ValueError(f"--fps must divide the recordings' {CONTROL_HZ} Hz (10, 5, 2 or 1), got {fps}")
    if video_codec not in video.CODECS:
        raise ValueError(f"--video-codec {video_codec!r}: one of {', '.join(video.CODECS)}")
    bags_root, out = Path(bags_root), Path(out)
    if out.exists() and any(out.iterdir()):
        raise ValueError(f"export: {out} is not empty; give a new folder")
    found = bags.scan(Path(bags_root))
    skipped = {str(p): "unfinished bag" for p in found["unfinished"]}
    chosen = []
    for path in found["finished"]:
        facts = bags.read_facts(path)
        if not all_episodes and facts.get("success") != "True":
            skipped[str(path)] = f"not a successful demonstration (success {facts.get('success', 'unrecorded')})"
            continue
        chosen.append((path, facts))
    if not chosen:
        raise ValueError(f"export: no {'finished' if all_episodes else 'successful, finished'} episode bags "
                         f"under {bags_root}")
    cameras, image_size, tactile_size = recorded_sensors(chosen[0][0])
    features = features_for(cameras, image_size, tactile_size)
    stride = CONTROL_HZ // fps
    writable_folder(out, "dataset folder")
    (out / "meta").mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".export_", dir=out))
    prep = Preprocessing(cameras=cameras, image_size=image_size or (1, 1), tactile_size=tactile_size or (1, 1),
                         tactile=bool(tactile_size))
    tasks: list[str] = []
    data_series = _FileSeries(fmt.DATA_FILE_SIZE_MB)
    data_writer = None
    rows: list[dict] = []
    episode_stats: list[dict] = []
    parts: dict[str, list[tuple[int, int, Path, int]]] = {c: [] for c in cameras}  # chunk, file, mp4, frames
    video_series = {c: _FileSeries(fmt.VIDEO_FILE_SIZE_MB) for c in cameras}
    frames_total = 0
    bar = tqdm(chosen, desc="export", unit="episode", disable=not progress)
    try:
        for path, facts in bar:
            try:
                arrays = decode_bag(path, prep)
            except Exception as error:  # noqa: BLE001 - a bag that cannot be read is skipped, named
                skipped[str(path)] = f"{type(error).__name__}: {error}".splitlines()[0]
                continue
            keep = np.arange(0, len(arrays["state"]), stride)
            length = len(keep)
            index = len(rows)
            task = INSTRUCTIONS.get(facts.get("task"), facts.get("task", "unknown"))
            if task not in tasks:
                tasks.append(task)
            frame_index = np.arange(length)
            columns = {
                "observation.state": arrays["state"][keep], "action": arrays["goal"][keep],
                **({TACTILE_KEY: arrays["tactile"][keep].astype(np.float32)} if tactile_size else {}),
                "timestamp": (frame_index / fps).astype(np.float32), "frame_index": frame_index,
                "episode_index": np.full(length, index), "index": frames_total + frame_index,
                "task_index": np.full(length, tasks.index(task)),
            }
            table = pa.Table.from_arrays([fmt.arrow_column(columns[name], features[name]) for name in columns],
                                         names=list(columns))
            table = table.replace_schema_metadata(fmt.data_schema_metadata(features))
            if data_series.place(length) and data_writer is not None:
                data_writer.close()
                data_writer = None
            data_path = out / fmt.DATA_PATH.format(chunk_index=data_series.chunk, file_index=data_series.file)
            if data_writer is None:
                data_path.parent.mkdir(parents=True, exist_ok=True)
                data_writer = pq.ParquetWriter(data_path, table.schema, compression="snappy", use_dictionary=True)
            data_writer.write_table(table)  # one row group per episode, as LeRobot writes
            data_series.frames += length
            data_series.size_mb = data_path.stat().st_size / 1e6
            stats = {name: (fmt.array_stats(values) if name == TACTILE_KEY else fmt.vector_stats(values))
                     for name, values in columns.items()}
            row = {"episode_index": index, "tasks": [task], "length": length,
                   "data/chunk_index": data_series.chunk, "data/file_index": data_series.file,
                   "dataset_from_index": frames_total, "dataset_to_index": frames_total + length}
            for c, camera in enumerate(cameras):
                frames = np.ascontiguousarray(arrays["images"][keep, c])
                stats[camera_key(camera)] = fmt.image_stats(frames)
                part = staging / f"{camera}_{index:06d}.mp4"
                video.encode(frames, part, fps, video_codec)
                series = video_series[camera]
                series.place(length, part.stat().st_size / 1e6)
                start = series.frames / fps
                parts[camera].append((series.chunk, series.file, part, length))
                series.frames += length
                series.size_mb += part.stat().st_size / 1e6
                key = camera_key(camera)
                row.update({f"videos/{key}/chunk_index": series.chunk, f"videos/{key}/file_index": series.file,
                            f"videos/{key}/from_timestamp": start, f"videos/{key}/to_timestamp": start + length / fps})
            row.update({f"stats/{name}/{stat}": np.asarray(value).tolist() for name, s in stats.items()
                        for stat, value in s.items()})
            row.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
            row.update({f"vital/{name}": str(facts.get(name, "")) for name in FACT_COLUMNS})
            row["vital/bag"] = str(path.relative_to(bags_root)) if path.is_relative_to(bags_root) else str(path)
            rows.append(row)
            episode_stats.append(stats)
            frames_total += length
        if data_writer is not None:
            data_writer.close()
            data_writer = None
        if not rows:
            raise ValueError(f"export: none of the {len(chosen)} episodes chosen under {bags_root} could be read")
        video_info = {}
        for camera in cameras:
            by_file: dict[tuple[int, int], list[Path]] = {}
            for chunk, file, part, _ in parts[camera]:
                by_file.setdefault((chunk, file), []).append(part)
            for (chunk, file), files in by_file.items():
                target = out / fmt.VIDEO_PATH.format(video_key=camera_key(camera), chunk_index=chunk, file_index=file)
                target.parent.mkdir(parents=True, exist_ok=True)
                video.concatenate(files, target)
                if (chunk, file) == (0, 0):
                    video_info[camera] = video.describe(video.probe(target), video_codec)
        features = features_for(cameras, image_size, tactile_size, video_info)
        episodes_path = out / fmt.EPISODES_PATH.format(chunk_index=0, file_index=0)
        episodes_path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(rows), episodes_path, compression="snappy")
        fmt.write_tasks(out / fmt.TASKS_PATH, tasks)
        totals = {name: fmt.aggregate([s[name] for s in episode_stats]) for name in episode_stats[0]}
        (out / fmt.STATS_PATH).write_text(json.dumps(fmt.to_json(totals), indent=4))
        info = {"codebase_version": fmt.CODEBASE_VERSION, "robot_type": ROBOT_TYPE, "total_episodes": len(rows),
                "total_frames": frames_total, "total_tasks": len(tasks), "chunks_size": fmt.CHUNKS_SIZE,
                "data_files_size_in_mb": fmt.DATA_FILE_SIZE_MB, "video_files_size_in_mb": fmt.VIDEO_FILE_SIZE_MB,
                "fps": fps, "splits": {"train": f"0:{len(rows)}"}, "data_path": fmt.DATA_PATH,
                "video_path": fmt.VIDEO_PATH if cameras else None, "features": features}
        (out / fmt.INFO_PATH).write_text(json.dumps(info, indent=4))
    except BaseException:
        if data_writer is not None:
            data_writer.close()
        shutil.rmtree(staging, ignore_errors=True)
        raise
    shutil.rmtree(staging, ignore_errors=True)
    for path, reason in skipped.items():
        print(f"export: skipped {path}: {reason}", file=sys.stderr)
    size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    return {"out": str(out), "episodes": len(rows), "frames": frames_total, "fps": fps, "cameras": list(cameras),
            "tactile": list(tactile_size or ()), "video_codec": video_codec, "skipped": skipped,
            "size_mb": round(size / 1e6, 1)}
