"""`vital import lerobot`: a LeRobotDataset v3.0 folder -> episode bags the trainer reads.

    import_lerobot("datasets/usb_plug", "bags_imported")

What maps: ``observation.state`` and ``action`` of 4 values (EE or goal x, y, z and gripper width, m;
by our names, or any 4 values in that order), camera features named ``observation.images.<camera>``
for our camera names (or ``cameras={"theirs": "ours"}``), as videos or images, and a (H, W, 3)
``observation.tactile`` map. Each becomes the messages our recorder would have written (EE pose,
finger states, goal pose and width, JPEG images, the strain map), stamped ``1 / fps`` apart. What
does not map is reported by name and not written: no value is guessed (a 6-joint state is not an
EE position; camera intrinsics the dataset does not hold get no camera_info).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from ..data.features import CAMERA_NAMES
from ..io import bags
from ..io import lab_messages as lm
from ..io import messages as msg
from ..io import topics as t
from ..io.files import writable_folder
from . import lerobot as fmt
from . import video
from .export import ACTION_NAMES, CONTROL_HZ, FACT_COLUMNS, INSTRUCTIONS, STATE_NAMES, TACTILE_KEY

TASK_OF_INSTRUCTION = {text: task for task, text in INSTRUCTIONS.items()}


def _vector(features: dict, key: str, names: list[str], what: str) -> str | None:
    """Why ``key`` cannot be our 4-value ``what`` (None if it can)."""
    feature = features.get(key)
    if feature is None:
        return f"{key}: not in the dataset; {what} is needed"
    if list(feature["shape"]) != [4]:
        return (f"{key}: shape {feature['shape']} with names {feature.get('names')}; {what} is 4 values "
                f"({', '.join(names)})")
    return None


class _Frames:
    """A camera's frames, episode by episode, from its MP4 files (decoded once, in order)."""

    def __init__(self) -> None:
        self.path: Path | None = None
        self.frames = None
        self.position = 0

    def take(self, path: Path, first: int, count: int) -> np.ndarray:
        if path != self.path or first < self.position:
            if self.frames is not None:
                self.frames.close()
            self.path, self.frames, self.position = path, video.decode(path), 0
        out = []
        for frame in self.frames:
            if self.position >= first:
                out.append(frame)
            self.position += 1
            if len(out) == count:
                break
        if len(out) != count:
            raise ValueError(f"{path}: {count} frames from frame {first} asked for, {len(out)} there")
        return np.stack(out)

    def close(self) -> None:
        if self.frames is not None:
            self.frames.close()


def plan(root: Path, cameras: dict[str, str] | None = None) -> dict:
    """What of the dataset at ``root`` maps to our bags: {"state", "action", "cameras": {key: ours},
    "tactile": key | None, "not_imported": {key: why}}; ValueError if state or action cannot map."""
    info = json.loads((Path(root) / fmt.INFO_PATH).read_text())
    if not str(info.get("codebase_version", "")).startswith("v3."):
        raise ValueError(f"{root}: codebase_version {info.get('codebase_version')!r}; this reads LeRobotDataset v3.x")
    features = info["features"]
    problems = [p for p in (_vector(features, "observation.state", STATE_NAMES, "the EE position and gripper width"),
                            _vector(features, "action", ACTION_NAMES, "the goal position and width")) if p]
    if problems:
        raise ValueError(f"{root}: cannot import: {'; '.join(problems)}")
    wanted = dict(cameras or {})
    mapped: dict[str, str] = {}
    not_imported: dict[str, str] = {}
    for key, feature in features.items():
        if key in ("observation.state", "action") or key in fmt.DEFAULT_FEATURES:
            continue
        if feature["dtype"] in ("video", "image"):
            theirs = key.removeprefix("observation.images.")
            ours = wanted.pop(theirs, theirs if theirs in CAMERA_NAMES else None)
            if ours not in CAMERA_NAMES:
                not_imported[key] = (f"no camera of ours is named {theirs!r} (ours: {', '.join(CAMERA_NAMES)}); "
                                     f"map it with --camera {theirs}=<ours>")
            elif list(feature["shape"])[2:] != [3]:
                not_imported[key] = f"shape {feature['shape']}: not an RGB image"
            else:
                mapped[key] = ours
        elif key == TACTILE_KEY and len(feature["shape"]) == 3 and feature["shape"][2] == 3:
            continue
        else:
            not_imported[key] = f"{feature['dtype']} {feature['shape']}: nothing in our bags holds it"
    if wanted:
        raise ValueError(f"{root}: --camera names {', '.join(wanted)}, which the dataset does not have")
    if len(set(mapped.values())) != len(mapped):
        raise ValueError(f"{root}: two of the dataset's cameras map to one of ours: {mapped}")
    tactile = TACTILE_KEY if TACTILE_KEY in features and TACTILE_KEY not in not_imported else None
    return {"info": info, "cameras": mapped, "tactile": tactile, "not_imported": not_imported}


def import_lerobot(root: Path, out: Path, cameras: dict[str, str] | None = None, task: str | None = None,
                   progress: bool = True) -> dict:
    """Write each episode of the LeRobotDataset at ``root`` as a bag under ``out/<task>/``; a
    summary with what was not imported and why. ``task`` names the bags' task where the dataset's
    episodes do not say (default: ours when the task string is one of ours, else "imported")."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    root, out = Path(root), Path(out)
    mapping = plan(root, cameras)
    info, features, fps = mapping["info"], mapping["info"]["features"], mapping["info"]["fps"]
    tasks = fmt.read_tasks(root / fmt.TASKS_PATH)
    episodes = [row for f in sorted((root / "meta" / "episodes").glob("*/*.parquet"))
                for row in pq.read_table(f).to_pylist()]
    writable_folder(out, "bag root")
    step_ns = round(1e9 / fps)
    frames = {key: _Frames() for key in mapping["cameras"] if features[key]["dtype"] == "video"}
    data_file, table = None, None
    written = []
    try:
        for episode in tqdm(episodes, desc="import", unit="episode", disable=not progress):
            index = episode["episode_index"]
            path = root / info["data_path"].format(chunk_index=episode["data/chunk_index"],
                                                   file_index=episode["data/file_index"])
            if path != data_file:
                data_file, table = path, pq.read_table(path)
            rows = table.filter(pa.array(table.column("episode_index").to_numpy() == index))
            if rows.num_rows != episode["length"]:
                raise ValueError(f"{path}: episode {index} has {rows.num_rows} rows, meta/episodes says {episode['length']}")
            state = fmt.array_from_column(rows.column("observation.state"), features["observation.state"])
            action = fmt.array_from_column(rows.column("action"), features["action"])
            tactile = (fmt.array_from_column(rows.column(TACTILE_KEY), features[TACTILE_KEY])
                       if mapping["tactile"] else None)
            images = {}
            for key, camera in mapping["cameras"].items():
                if features[key]["dtype"] == "video":
                    file = root / info["video_path"].format(video_key=key, chunk_index=episode[f"videos/{key}/chunk_index"],
                                                            file_index=episode[f"videos/{key}/file_index"])
                    first = round(episode[f"videos/{key}/from_timestamp"] * fps)
                    images[camera] = frames[key].take(file, first, episode["length"])
                else:  # PNG bytes in the data file
                    images[camera] = np.stack([cv2.cvtColor(cv2.imdecode(np.frombuffer(cell["bytes"], np.uint8),
                                                                         cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
                                               for cell in rows.column(key).to_pylist()])
            facts = {name: episode[f"vital/{name}"] for name in FACT_COLUMNS
                     if episode.get(f"vital/{name}") not in (None, "")}
            task_string = tasks[int(rows.column("task_index")[0].as_py())] if tasks else ""
            facts.setdefault("task", task or TASK_OF_INSTRUCTION.get(task_string, "imported"))
            facts.setdefault("seed", index)
            facts.setdefault("success", "unknown")
            facts.update({"operator": facts.get("operator", "unknown"), "source": f"lerobot import of {root}",
                          "lerobot_episode": index, "lerobot_task": task_string})
            writer = bags.EpisodeWriter(bags.episode_dir(out, facts["task"]), facts)
            start_ns = time.time_ns()
            try:
                for i in range(episode["length"]):
                    ns = start_ns + i * step_ns
                    pairs = [(t.EE_POSE, msg.pose_stamped(ns, t.WORLD_FRAME, state[i, :3])),
                             (t.GRIPPER_STATES, lm.fingers_at_width(ns, state[i, 3])),
                             *lm.goal_messages(ns, action[i])]
                    for camera, frames_of in images.items():
                        pairs.append((t.camera_compressed(camera),
                                      msg.compressed_image(ns, t.camera_frame(camera), frames_of[i])))
                    if tactile is not None:
                        pairs.append((t.TACTILE_STRAIN, msg.image(ns, t.GELSIGHT_FRAME, tactile[i], "32FC3")))
                    for topic, data in pairs:
                        writer.write(topic, ns, data)
            except BaseException:
                writer.discard()
                raise
            written.append(str(writer.close()))
    finally:
        for decoder in frames.values():
            decoder.close()
    for key, why in mapping["not_imported"].items():
        print(f"import: not imported {key}: {why}", file=sys.stderr)
    rate = None
    if fps != CONTROL_HZ:  # not resampled: that would be a guess at what happened between frames
        rate = (f"the dataset runs at {fps} fps and its bags step {1000 / fps:.0f} ms apart; the lab and the "
                f"policies step at {CONTROL_HZ} Hz, and the trainer takes each frame as a step")
        print(f"import: {rate}", file=sys.stderr)
    return {"rate": rate, "bags": written, "episodes": len(written), "cameras": mapping["cameras"],
            "tactile": mapping["tactile"], "not_imported": mapping["not_imported"],
            "camera_info": "not written: the dataset holds no camera intrinsics" if mapping["cameras"] else None}
