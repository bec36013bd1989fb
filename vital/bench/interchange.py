"""`vital bench interchange`: bags -> LeRobotDataset -> bags, timed, with what the round trip changes.

The first ``episodes`` successful bags under ``bags`` are exported (into a temporary folder unless
``out``), checked against the v3.0 layout, imported back, and both sets loaded as training arrays
at the bags' own resolution: state, goal and tactile must come back equal; the images went JPEG ->
video -> JPEG, and their error is the figure (mean and 99th percentile absolute error of 255, PSNR).
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from ..data.dataset import Preprocessing, decode_bag
from ..interchange import lerobot as fmt
from ..interchange.export import export_lerobot, recorded_sensors
from ..interchange.importer import import_lerobot
from ..io import bags


def bench_interchange(bags_root: Path, episodes: int = 5, video_codec: str = "libsvtav1", out: Path | None = None) -> dict:
    chosen = [p for p in bags.scan(Path(bags_root))["finished"] if bags.read_facts(p).get("success") == "True"][:episodes]
    if not chosen:
        raise ValueError(f"bench interchange: no successful episode bags under {bags_root}")
    work = Path(out) if out else Path(tempfile.mkdtemp(prefix="vital_interchange_"))
    source = work / "source" / "task"
    source.mkdir(parents=True, exist_ok=True)
    for path in chosen:  # the chosen episodes alone, as a bag folder
        (source / path.name).symlink_to(path.resolve())
    try:
        began = time.perf_counter()
        report = export_lerobot(source, work / "dataset", video_codec=video_codec, progress=False)
        exported = time.perf_counter()
        problems = fmt.validate(work / "dataset")
        checked = time.perf_counter()
        imported = import_lerobot(work / "dataset", work / "imported", progress=False)
        done = time.perf_counter()
        cameras, image_size, tactile_size = recorded_sensors(chosen[0])
        prep = Preprocessing(cameras=cameras, image_size=image_size, tactile_size=tactile_size or (1, 1),
                             tactile=bool(tactile_size))
        histogram, exact = np.zeros(256, np.int64), {"state": True, "goal": True, "tactile": True}
        for original, again in zip(chosen, imported["bags"]):
            a, b = decode_bag(original, prep), decode_bag(Path(again), prep)
            for name in exact:
                exact[name] &= bool(np.array_equal(a[name], b[name]))
            for frame_a, frame_b in zip(a["images"], b["images"]):  # a frame at a time: an episode's is 100s of MB
                histogram += np.bincount(cv2.absdiff(frame_a, frame_b).ravel(), minlength=256)
        levels = np.arange(256)
        mean = float((histogram * levels).sum() / histogram.sum())
        mse = float((histogram * levels ** 2).sum() / histogram.sum())
        p99 = int(np.searchsorted(np.cumsum(histogram), 0.99 * histogram.sum()))
        sizes = {part: round(sum(f.stat().st_size for f in (work / "dataset" / part).rglob("*") if f.is_file()) / 1e6, 1)
                 for part in ("data", "videos", "meta")}
        frames = report["frames"]
        return {
            "episodes": report["episodes"], "frames": frames, "cameras": report["cameras"],
            "image": list(image_size), "tactile": list(tactile_size or ()), "video_codec": video_codec,
            "export_s": round(exported - began, 1), "export_ms_per_frame": round(1000 * (exported - began) / frames, 1),
            "check_s": round(checked - exported, 1), "import_s": round(done - checked, 1),
            "violations": problems, "size_mb": sizes, "mb_per_frame": round(sum(sizes.values()) / frames, 3),
            "equal_after_round_trip": exact,
            "image_abs_error": {"mean": round(mean, 2), "p99": p99, "max": int(np.flatnonzero(histogram).max())},
            "image_psnr_db": round(10 * np.log10(255.0 ** 2 / mse), 1) if mse else None,
        }
    finally:
        if out is None:
            shutil.rmtree(work, ignore_errors=True)
