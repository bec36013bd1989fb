"""LeRobotDataset v3.0 export, validation and import on real bags (`vital collect`), read back by
independent readers (pyarrow, pandas, FFmpeg); the bag viewer in a real browser."""

import json
import shutil

import numpy as np
import pytest

from vital.data.dataset import Preprocessing, load_episodes
from vital.interchange import lerobot as fmt
from vital.interchange import video
from vital.interchange.export import ACTION_NAMES, STATE_NAMES, TACTILE_KEY, camera_key, export_lerobot
from vital.interchange.importer import import_lerobot, plan
from vital.interchange.viewer import view
from vital.io import bags

CAMERAS = ("wrist", "front", "left", "right", "back", "top")
#: images go bag JPEG -> AV1 (CRF 30) -> JPEG again: mean absolute error per pixel and channel, of 255
IMAGE_TOLERANCE = 6.0


@pytest.fixture(scope="module")
def exported(small_bags, tmp_path_factory):
    out = tmp_path_factory.mktemp("lerobot") / "usb_plug"
    report = export_lerobot(small_bags / "usb_plug", out, progress=False)
    return out, report


def test_the_export_is_a_valid_v3_dataset_that_independent_readers_read_back(exported, small_bags):
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq

    out, report = exported
    assert fmt.validate(out) == []
    successful = [p for p in bags.scan(small_bags / "usb_plug")["finished"] if bags.read_facts(p)["success"] == "True"]
    assert report["episodes"] == len(successful) > 0 and report["cameras"] == list(CAMERAS)
    info = json.loads((out / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 10 and info["total_episodes"] == report["episodes"]
    features = info["features"]
    assert features["observation.state"] == {"dtype": "float32", "shape": [4], "names": STATE_NAMES}
    assert features["action"]["names"] == ACTION_NAMES and features[TACTILE_KEY]["shape"] == [240, 320, 3]
    for camera in CAMERAS:
        feature = features[camera_key(camera)]
        assert feature["dtype"] == "video" and feature["shape"] == [48, 64, 3]
        assert feature["info"]["video.codec"] == "av1" and feature["info"]["video.pix_fmt"] == "yuv420p"

    files = sorted((out / "data").glob("*/*.parquet"))  # a new file once one passes 100 MB: the tactile maps
    data = pa.concat_tables(pq.read_table(f) for f in files)
    assert data.column_names == ["observation.state", "action", TACTILE_KEY, "timestamp", "frame_index",
                                 "episode_index", "index", "task_index"]
    assert data.num_rows == info["total_frames"] and data.column("index").to_pylist() == list(range(data.num_rows))
    state_type = data.schema.field("observation.state").type
    assert pa.types.is_fixed_size_list(state_type) and state_type.list_size == 4 and state_type.value_type == pa.float32()
    assert json.loads(data.schema.metadata[b"huggingface"])["info"]["features"][TACTILE_KEY]["_type"] == "Array3D"

    tasks = pd.read_parquet(out / "meta/tasks.parquet")  # as LeRobot reads it: the task string is the index
    assert tasks.index.name == "task" and list(tasks.index) == ["insert the USB plug into its socket"]
    episodes = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [e["length"] for e in episodes] == [int((data.column("episode_index").to_numpy() == i).sum())
                                               for i in range(len(episodes))]
    assert {e["vital/seed"] for e in episodes} <= {"20", "21", "22"} and episodes[0]["vital/pad"] == "train"
    assert episodes[0]["vital/operator"] == "scripted" and episodes[0]["vital/task"] == "usb_plug"

    for camera in CAMERAS:  # each camera's file: every episode's frames end to end at 10 fps
        mp4 = out / f"videos/{camera_key(camera)}/chunk-000/file-000.mp4"
        assert video.frame_count(mp4) == info["total_frames"] and abs(video.probe(mp4)["fps"] - 10) < 1e-6
        assert episodes[-1][f"videos/{camera_key(camera)}/to_timestamp"] == pytest.approx(info["total_frames"] / 10)

    stats = json.loads((out / "meta/stats.json").read_text())
    assert set(stats) == set(features)
    assert np.shape(stats[camera_key("wrist")]["mean"]) == (3, 1, 1) and np.shape(stats[TACTILE_KEY]["q99"]) == (3,)
    state = fmt.array_from_column(data.column("observation.state"), features["observation.state"])
    assert np.allclose(stats["observation.state"]["min"], state.min(0)) and stats["observation.state"]["count"] == [len(state)]


def test_huggingface_datasets_loads_the_data_as_lerobot_does_and_each_frame_sits_at_its_timestamp(exported, tmp_path):
    """LeRobot reads the data parquet with `datasets.Dataset.from_parquet` and the features info.json
    declares (`get_hf_features_from_features`), and a camera's frame i at from_timestamp + i / fps
    of its MP4, within 1e-4 s: both, with Hugging Face's library and FFmpeg's own timestamps."""
    import datasets
    import pyarrow.parquet as pq

    out, _ = exported
    info = json.loads((out / "meta/info.json").read_text())
    hf = {}
    for name, feature in info["features"].items():
        if feature["dtype"] == "video":
            continue
        shape = feature["shape"]
        hf[name] = (datasets.Value(feature["dtype"]) if shape == [1] else
                    datasets.Sequence(datasets.Value(feature["dtype"]), length=shape[0]) if len(shape) == 1 else
                    datasets.Array3D(shape=tuple(shape), dtype=feature["dtype"]))
    files = [str(f) for f in sorted((out / "data").glob("*/*.parquet"))]
    loaded = datasets.Dataset.from_parquet(files, features=datasets.Features(hf), cache_dir=str(tmp_path / "hf"))
    assert len(loaded) == info["total_frames"]
    row = loaded.with_format("numpy")[info["total_frames"] - 1]
    assert row["observation.tactile"].shape == (240, 320, 3) and row["observation.state"].shape == (4,)
    last = pq.read_table(files[-1])
    assert np.array_equal(row["observation.tactile"], fmt.array_from_column(last.column(TACTILE_KEY)[-1:],
                                                                            info["features"][TACTILE_KEY])[0])
    assert row["index"] == info["total_frames"] - 1

    episodes = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    key = camera_key("wrist")
    stamps = video.frame_times(out / f"videos/{key}/chunk-000/file-000.mp4")
    for e in episodes:
        first = round(e[f"videos/{key}/from_timestamp"] * info["fps"])
        wanted = e[f"videos/{key}/from_timestamp"] + np.arange(e["length"]) / info["fps"]
        assert np.abs(stamps[first:first + e["length"]] - wanted).max() <= fmt.TIMESTAMP_TOLERANCE_S


def test_bags_exported_and_imported_again_give_the_same_training_arrays(exported, small_bags, tmp_path):
    out, _ = exported
    report = import_lerobot(out, tmp_path / "bags", progress=False)
    assert report["not_imported"] == {} and report["tactile"] == TACTILE_KEY
    prep = Preprocessing(image_size=(48, 64), tactile_size=(240, 320))
    before = load_episodes(small_bags / "usb_plug", prep, cache_dir=tmp_path / "cache")
    after = load_episodes(tmp_path / "bags" / "usb_plug", prep, cache_dir=tmp_path / "cache")
    assert len(after) == len(before) == report["episodes"]
    errors = []
    for a, b in zip(before, after):
        assert {k: b.facts[k] for k in ("task", "seed", "pad", "operator", "success")} == \
               {k: a.facts[k] for k in ("task", "seed", "pad", "operator", "success")}
        assert np.array_equal(a.state, b.state) and np.array_equal(a.goal, b.goal)  # float32 through float32
        assert np.array_equal(a.tactile, b.tactile)
        errors.append(np.abs(np.asarray(a.images, float) - np.asarray(b.images, float)).mean())
    print("image round trip, mean abs error per episode (of 255):", np.round(errors, 2).tolist())
    assert max(errors) < IMAGE_TOLERANCE


def test_a_dataset_with_a_camera_as_png_images_in_its_parquet_imports_too(exported, tmp_path):
    """LeRobot's other camera storage: dtype "image", PNG bytes in the data parquet (as a dataset
    recorded with use_videos=False has it), here the wrist camera of the export re-stored that way."""
    import cv2
    import pyarrow as pa
    import pyarrow.parquet as pq

    out, _ = exported
    images = tmp_path / "images"
    shutil.copytree(out, images, ignore=shutil.ignore_patterns("observation.images.wrist"))
    info = json.loads((images / "meta/info.json").read_text())
    key = camera_key("wrist")
    info["features"][key] = {"dtype": "image", "shape": [48, 64, 3], "names": fmt.IMAGE_NAMES}
    (images / "meta/info.json").write_text(json.dumps(info))
    frames = list(video.decode(out / f"videos/{key}/chunk-000/file-000.mp4"))
    first_video_frame = frames[0]
    done = 0
    for f in sorted((images / "data").glob("*/*.parquet")):
        table = pq.read_table(f)
        pngs = [{"bytes": cv2.imencode(".png", cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))[1].tobytes(),
                 "path": f"frame-{i:06d}.png"} for i, frame in enumerate(frames[done:done + table.num_rows])]
        done += table.num_rows
        pq.write_table(table.append_column(key, pa.array(pngs)), f)
    report = import_lerobot(images, tmp_path / "bags", progress=False)
    assert report["cameras"][key] == "wrist" and report["not_imported"] == {}
    prep = Preprocessing(cameras=("wrist", "front"), image_size=(48, 64), tactile_size=(240, 320))
    episodes = load_episodes(tmp_path / "bags" / "usb_plug", prep, cache_dir=tmp_path / "cache")
    assert len(episodes) == report["episodes"]
    # the wrist's first frame: the video's, through a lossless PNG, then our JPEG
    wrist = np.asarray(episodes[0].images[0, 0], float)
    assert np.abs(wrist - first_video_frame.astype(float)).mean() < IMAGE_TOLERANCE


def test_the_validator_names_each_violation(exported, tmp_path):
    out, _ = exported
    broken = tmp_path / "broken"
    shutil.copytree(out, broken)
    info = json.loads((broken / "meta/info.json").read_text())
    info["total_frames"] += 1
    info["total_videos"] = 6
    (broken / "meta/info.json").write_text(json.dumps(info))
    (broken / f"videos/{camera_key('top')}/chunk-000/file-000.mp4").unlink()
    import pyarrow as pa
    import pyarrow.parquet as pq

    tasks = pq.read_table(broken / "meta/tasks.parquet").replace_schema_metadata({})
    pq.write_table(tasks, broken / "meta/tasks.parquet")
    (broken / "meta/stats.json").write_text(json.dumps({k: v for k, v in json.loads(
        (out / "meta/stats.json").read_text()).items() if k != "action"}))
    data = pq.read_table(broken / "data/chunk-000/file-000.parquet")
    pq.write_table(data.append_column("extra", pa.array(np.zeros(data.num_rows))), broken / "data/chunk-000/file-000.parquet")
    problems = fmt.validate(broken)
    text = "\n".join(problems)
    for expected in ("'total_videos' is v2.1's", "lengths add up to", f"videos/{camera_key('top')}/chunk-000/file-000.mp4: missing",
                     "the task strings must be the pandas index", "no statistics of action",
                     "data/chunk-000/file-000.parquet: columns"):
        assert expected in text, (expected, problems)


def test_import_names_what_does_not_map_and_refuses_a_state_it_cannot_read(exported, tmp_path):
    out, _ = exported
    renamed = tmp_path / "renamed"
    shutil.copytree(out, renamed, ignore=shutil.ignore_patterns("*.mp4", "*.parquet"))
    info = json.loads((renamed / "meta/info.json").read_text())
    info["features"]["observation.images.laptop"] = info["features"].pop(camera_key("top"))
    info["features"]["observation.effort"] = {"dtype": "float32", "shape": [7], "names": None}
    (renamed / "meta/info.json").write_text(json.dumps(info))
    mapping = plan(renamed)
    assert "observation.images.laptop" in mapping["not_imported"] and "--camera laptop=" in \
        mapping["not_imported"]["observation.images.laptop"]
    assert "observation.effort" in mapping["not_imported"]
    assert plan(renamed, cameras={"laptop": "top"})["cameras"]["observation.images.laptop"] == "top"
    info["features"]["observation.state"] = {"dtype": "float32", "shape": [7], "names": [f"joint{i}" for i in range(7)]}
    (renamed / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(ValueError, match=r"observation.state: shape \[7\]"):
        plan(renamed)


def test_view_writes_a_page_with_a_scrubber_that_a_browser_moves_through_the_steps(small_bags, tmp_path):
    from playwright.sync_api import sync_playwright

    bag = bags.scan(small_bags / "usb_plug")["finished"][0]
    length = len(load_episodes(small_bags / "usb_plug", Preprocessing(image_size=(48, 64)), cache_dir=tmp_path)[0])
    page_report = view(bag, tmp_path / "episode.html")
    assert page_report["steps"] == length
    film = view(bag, tmp_path / "episode.mp4")
    assert video.frame_count(tmp_path / "episode.mp4") == film["steps"] == length

    chromium_path = shutil.which("chromium") or shutil.which("chromium-browser")
    assert chromium_path, "no chromium: `make test` installs Debian's (make browser-deps)"
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=chromium_path, args=["--no-sandbox"])
        try:
            page = browser.new_page()
            errors = []
            page.on("pageerror", lambda error: errors.append(str(error)))
            page.goto((tmp_path / "episode.html").as_uri())
            first = page.get_attribute("#frame", "src")
            assert first.startswith("data:image/jpeg;base64,") and page.text_content("#label") == "0"
            page.keyboard.press("ArrowRight")
            page.keyboard.press("ArrowRight")
            assert page.text_content("#label") == "2" and page.get_attribute("#frame", "src") != first
            page.fill("#step", str(length - 1))  # the slider to its end
            page.dispatch_event("#step", "input")
            assert page.text_content("#label") == str(length - 1)
            assert page.eval_on_selector("#step", "s => s.max") == str(length - 1)
            assert page.locator("#plot path").count() == 8  # state and goal of x, y, z, width
            assert errors == []
        finally:
            browser.close()
