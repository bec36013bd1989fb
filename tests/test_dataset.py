"""Episode bags -> aligned arrays: alignment against the lab itself, cache, bad bags, splits, stats."""

import dataclasses
import shutil

import numpy as np
import pytest

from sim_bridge import Lab, LabConfig
from sim_bridge.operators import run_episode
from vital.data import dataset
from vital.data.dataset import (STD_FLOOR, Episode, Preprocessing, load_episode, load_episodes, normalisation_stats,
                                sample_timesteps, split_episodes)
from vital.io import bags
from vital.io import lab_messages as lm
from vital.io import topics as t

SMALL = Preprocessing(image_size=(48, 64), tactile_size=(60, 80))
SMALL_OBJECTS = dataclasses.replace(SMALL, cameras=("wrist",), objects=True)  # one camera: a faster decode


def episode_dirs(root):
    return sorted((root / "usb_plug").glob("episode_*"))


def test_arrays_match_what_the_lab_did(small_bags, tmp_path):
    episode = load_episode(episode_dirs(small_bags)[0], SMALL, tmp_path)
    with_objects = load_episode(episode_dirs(small_bags)[0], SMALL_OBJECTS, tmp_path)
    states, goals, objects = [], [], []

    def record(obs, goal, info):
        goals.append(goal)
        states.append([*obs["ee_pos"], obs["gripper_width"]])
        objects.append(lab.privileged_state()["objects"])

    with Lab(LabConfig(height=48, width=64)) as lab:
        first = lab.reset("usb_plug", 20)
        states.append([*first["ee_pos"], first["gripper_width"]])
        objects.append(lab.privileged_state()["objects"])
        summary = run_episode(lab, "usb_plug", 20, on_step=record)
    assert len(episode) == summary["steps"] == int(episode.facts["steps"])
    np.testing.assert_allclose(episode.state, np.array(states[:-1]), atol=1e-6)  # obs before each goal
    np.testing.assert_allclose(episode.goal, np.array(goals), atol=1e-6)
    assert episode.images.shape == (len(episode), 6, 48, 64, 3) and episode.images.dtype == np.uint8
    assert episode.tactile.shape == (len(episode), 60, 80, 3)
    assert episode.facts["task"] == "usb_plug" and episode.facts["pad"] == "train"

    # the object poses: the lab's privileged state at each step (the state the step's observation shows)
    assert episode.objects is None and episode.object_names == ()
    assert with_objects.objects.shape == (len(episode), 4, 7) and with_objects.objects.dtype == np.float32
    assert with_objects.object_names == t.OBJECT_NAMES["usb_plug"] == ("plug", "plug_tip", "target_port", "holder")
    for i in (0, 1, len(episode) // 2, len(episode) - 1):
        for k, name in enumerate(with_objects.object_names):
            value = objects[i][name]  # a pose (x, y, z, qw, qx, qy, qz) or a point (x, y, z)
            np.testing.assert_allclose(with_objects.objects[i, k, :len(value)], value, atol=1e-6)
    np.testing.assert_allclose(with_objects.objects, [lm.object_array("usb_plug", o) for o in objects[:-1]], atol=1e-6)
    assert np.ptp(with_objects.objects[:, 0, :3], axis=0).max() > 0.05  # the plug moves
    for name in ("tactile", "state", "goal"):  # the rest is what the preprocessing without objects gives
        assert np.array_equal(getattr(with_objects, name), getattr(episode, name)), name
    assert np.array_equal(with_objects.images[:, 0], episode.images[:, 0])  # the wrist camera
    again = load_episode(episode_dirs(small_bags)[0], SMALL_OBJECTS, tmp_path)
    assert again.from_cache and np.array_equal(again.objects, with_objects.objects)


def test_cache_keys_without_objects_are_those_of_before():
    """Preprocessing without objects keys the cache as before the option existed (no rebuilds)."""
    assert Preprocessing().key() == (
        '{"cameras": ["wrist", "front", "left", "right", "back", "top"], "image_size": [240, 320], '
        '"tactile_lag": 0, "tactile_size": [240, 320], "version": 1}')
    assert SMALL.key() == (
        '{"cameras": ["wrist", "front", "left", "right", "back", "top"], "image_size": [48, 64], '
        '"tactile_lag": 0, "tactile_size": [60, 80], "version": 1}')
    assert '"objects": true' in dataclasses.replace(SMALL, objects=True).key()

    class Config:  # a stage's config with or without the flag
        cameras, image_size, tactile_size, tactile_lag = ("wrist",), (24, 32), (24, 32), 0

    assert Preprocessing.of(Config()).objects is False
    Config.objects = True
    assert Preprocessing.of(Config()).objects is True


def test_a_sim_bag_without_object_poses_loads_as_before_and_is_skipped_when_they_are_asked_for(
        small_bags, tmp_path, capsys):
    """A sim bag recorded before /sim/object_poses existed: the same bag less that topic."""
    source, other = episode_dirs(small_bags)[:2]
    root = tmp_path / "bags"
    facts = {k: v for k, v in bags.read_metadata(source)["custom_data"].items() if k != "objects"}
    writer = bags.EpisodeWriter(root / "usb_plug" / "episode_0000", facts)
    for topic, log_ns, data in bags.read_raw_messages(source):
        if topic != t.OBJECT_POSES:
            writer.write(topic, log_ns, data)
    older = writer.close()
    shutil.copytree(other, root / "usb_plug" / "episode_0001")

    plain = load_episodes(root, SMALL, tmp_path / "cache")
    assert [e.name for e in plain] == [str(older), str(root / "usb_plug" / "episode_0001")]
    assert all(e.objects is None for e in plain)
    original = load_episode(source, SMALL, tmp_path / "cache")
    for name in dataset.ARRAYS:
        assert np.array_equal(getattr(plain[0], name), getattr(original, name)), name
    assert capsys.readouterr().err == ""

    (sim,) = load_episodes(root, SMALL_OBJECTS, tmp_path / "cache")
    assert sim.name == str(root / "usb_plug" / "episode_0001") and sim.objects.shape == (len(sim), 4, 7)
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"skipping {older}: BagError: no object poses (/sim/object_poses, sim-only")


def test_a_real_robot_bag_loads_without_objects_and_is_skipped_with_them(tmp_path, capsys):
    """A bag as a real robot's recorder writes it (the lab's message builders, no sim-only topic)."""
    from test_bags import write_steps

    writer = bags.EpisodeWriter(tmp_path / "bags" / "usb_plug" / "episode_0000",
                                {"task": "usb_plug", "operator": "vr", "success": "True"})
    write_steps(writer, 12)
    path = writer.close()
    prep = Preprocessing(cameras=("top",), image_size=(24, 32), tactile_size=(24, 32))
    (episode,) = load_episodes(tmp_path / "bags", prep, tmp_path / "cache")
    assert len(episode) == 12 and episode.objects is None
    assert capsys.readouterr().err == ""
    with pytest.raises(ValueError, match="no usable episode bags"):
        load_episodes(tmp_path / "bags", dataclasses.replace(prep, objects=True), tmp_path / "cache")
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith(f"skipping {path}: BagError: no object poses (/sim/object_poses")


def test_second_read_decodes_nothing_and_a_changed_option_rebuilds(small_bags, tmp_path, monkeypatch):
    path = episode_dirs(small_bags)[1]
    first = load_episode(path, SMALL, tmp_path)
    assert not first.from_cache

    def no_decoding(*args):
        raise AssertionError("decoded a bag that is in the cache")

    monkeypatch.setattr(dataset, "decode_bag", no_decoding)
    second = load_episode(path, SMALL, tmp_path)
    assert second.from_cache
    assert np.array_equal(first.images, second.images) and np.array_equal(first.goal, second.goal)
    monkeypatch.undo()
    lagged = load_episode(path, Preprocessing(image_size=(48, 64), tactile_size=(60, 80), tactile_lag=2), tmp_path)
    assert not lagged.from_cache
    assert np.array_equal(lagged.tactile[5:], first.tactile[3:-2]) and np.array_equal(lagged.tactile[:2], first.tactile[[0, 0]])


def test_corrupt_and_unfinished_bags_are_skipped_and_named(small_bags, tmp_path, capsys):
    root = tmp_path / "bags"
    shutil.copytree(small_bags, root)
    dirs = episode_dirs(root)
    mcap = next(dirs[0].glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 3])  # truncated, metadata still there
    (dirs[1] / "metadata.yaml").unlink()  # unfinished
    episodes = load_episodes(root, SMALL, tmp_path / "cache")
    assert [e.name for e in episodes] == [str(dirs[2])]
    err = capsys.readouterr().err.splitlines()
    assert any(line.startswith(f"skipping {dirs[0]}:") for line in err)
    assert any(line.startswith(f"skipping {dirs[1]}: unfinished") for line in err)
    assert len(err) == 2


def fake_episode(length, name="e"):
    return Episode(name=name, facts={}, images=np.zeros((length, 1, 2, 2, 3), np.uint8),
                   tactile=np.zeros((length, 2, 2, 3), np.float16), state=np.zeros((length, 4), np.float32),
                   goal=np.zeros((length, 4), np.float32))


def test_split_is_by_episode_and_deterministic():
    episodes = [fake_episode(10, f"e{i}") for i in range(100)]
    train, val = split_episodes(episodes, 0.2, seed=3)
    assert len(train) == 80 and len(val) == 20
    assert not {e.name for e in train} & {e.name for e in val}
    assert [e.name for e in split_episodes(episodes, 0.2, seed=3)[1]] == [e.name for e in val]
    assert [e.name for e in split_episodes(episodes, 0.2, seed=4)[1]] != [e.name for e in val]


def test_statistics_floor_the_std_of_constant_channels(small_bags, tmp_path):
    stats = normalisation_stats([load_episode(episode_dirs(small_bags)[0], SMALL, tmp_path)])
    assert all(s >= STD_FLOOR for part in stats.values() for s in part["std"])
    constant = normalisation_stats([fake_episode(20)])
    assert constant["state"]["std"] == [pytest.approx(STD_FLOOR)] * 4


def test_statistics_in_chunks_equal_numpy_on_all_frames(small_bags, tmp_path):
    episodes = [load_episode(d, SMALL, tmp_path) for d in episode_dirs(small_bags)]
    stats = normalisation_stats(episodes, max_frames=10**6)  # every frame, in chunks of 64
    images = np.concatenate([e.images for e in episodes]).astype(np.float64) / 255.0
    tactile = np.concatenate([e.tactile for e in episodes]).astype(np.float64)
    for key, array in (("image", images), ("tactile", tactile)):
        axes = tuple(range(array.ndim - 1))
        assert stats[key]["mean"] == pytest.approx(array.mean(axis=axes).tolist(), rel=1e-5, abs=1e-7)
        assert stats[key]["std"] == pytest.approx(np.maximum(array.std(axis=axes), STD_FLOOR).tolist(), rel=1e-4)


def test_timestep_sampling_respects_dt_min():
    rng = np.random.default_rng(0)
    for length in (61, 80, 200):
        for _ in range(200):
            steps = sample_timesteps(length, 7, 10, rng)
            assert len(steps) == 7 and steps.min() >= 0 and steps.max() < length
            assert np.all(np.diff(steps) >= 10)
    with pytest.raises(ValueError, match="episode_0042 has 60 steps: 7 samples at least 10 apart need 61"):
        sample_timesteps(60, 7, 10, rng, name="episode_0042")


def test_bad_preprocessing_is_named():
    with pytest.raises(ValueError, match="Preprocessing.cameras"):
        Preprocessing(cameras=("wrist", "ceiling"))
    with pytest.raises(ValueError, match="tactile_lag"):
        Preprocessing(tactile_lag=-1)
