"""A full disk, a read-only bags folder and an exhausted cache folder: each ends the work it stops
with one clear line, and no finished episode or checkpoint is lost or left half-written."""

import shutil
import subprocess
import sys

import pytest
from std_srvs.srv import Trigger

from ros_procs import call, node, stop
from vital.io import bags
from vital.io import topics as t


def _one_line_error(done: subprocess.CompletedProcess, *words: str) -> None:
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 2 and len(lines) == 1, done.stderr
    for word in words:
        assert word in lines[0], lines[0]


def _small_episode(tmp_path):
    """A finished episode of a few hundred bytes (real MCAP, as bags.EpisodeWriter writes them)."""
    from vital.io import messages as msg

    writer = bags.EpisodeWriter(tmp_path / "src" / "usb_plug" / "episode_0000", {"task": "usb_plug", "seed": 0})
    for i in range(5):
        writer.write(t.JOINT_STATES, 1_000_000_000 + i * 100_000_000,
                     msg.joint_state(1_000_000_000 + i * 100_000_000, t.FINGER_NAMES, [0.01, 0.01]))
    return writer.close()


def test_read_only_bags_folder_refuses_work_in_one_line_and_keeps_its_episodes(read_only_disk, tmp_path):
    mount, fill = read_only_disk
    episode = _small_episode(tmp_path)
    unfinished = tmp_path / "src" / "usb_plug" / "episode_0001"
    shutil.copytree(episode, unfinished)
    (unfinished / "metadata.yaml").unlink()  # as a killed recorder leaves one
    fill(lambda root: shutil.copytree(tmp_path / "src", root, dirs_exist_ok=True))
    before = {p.name: p.read_bytes() for p in sorted((mount / "usb_plug").rglob("*")) if p.is_file()}

    vital = [sys.executable, "-m", "vital"]
    _one_line_error(subprocess.run([*vital, "collect", "--task", "usb_plug", "--episodes", "1", "--out", str(mount)],
                                   capture_output=True, text=True, timeout=300), "bag root", "not writable",
                    "Read-only file system")
    _one_line_error(subprocess.run([*vital, "bags", str(mount / "usb_plug"), "--recover"], capture_output=True,
                                   text=True, timeout=300), "Read-only file system")
    recorder = node("recorder_node", f"out:={mount}")
    response = call(t.RECORDER_START, Trigger, Trigger.Request(), check=False)
    assert not response.success and "cannot create episode" in response.message and "Read-only" in response.message
    assert recorder.poll() is None  # still up: another out, or the same once writable, works
    stop(recorder)
    after = {p.name: p.read_bytes() for p in sorted((mount / "usb_plug").rglob("*")) if p.is_file()}
    assert after == before
    assert bags.scan(mount / "usb_plug")["finished"] == [mount / "usb_plug" / "episode_0000"]


def test_training_into_a_read_only_folder_stops_before_it_starts(read_only_disk, small_bags, tmp_path):
    pytest.importorskip("torch", reason="training needs the learning extra")
    mount, fill = read_only_disk
    fill(lambda root: None)
    for command in (["train", "act", "--bags", str(small_bags / "usb_plug"), "--modality", "vision", "--steps", "1"],
                    ["pretrain", "--bags", str(small_bags / "usb_plug"), "--set", "steps=1"]):
        done = subprocess.run([sys.executable, "-m", "vital", *command, "--out", str(mount / "run" / "x.pt")],
                              capture_output=True, text=True, timeout=300)
        _one_line_error(done, "folder", "is not writable")


def test_exhausted_cache_folder_stops_loading_in_one_line_and_leaves_no_partial_entry(tiny_disk, small_bags):
    from vital.data.dataset import CacheUnwritable, Preprocessing, load_episodes

    prep = Preprocessing(cameras=("wrist",), image_size=(48, 64), tactile=True, tactile_size=(240, 320))
    with pytest.raises(CacheUnwritable) as caught:  # full-size strain maps: over 3 MiB an episode
        load_episodes(small_bags / "usb_plug", prep, cache_dir=tiny_disk)
    text = str(caught.value)
    # numpy's np.save says "Not enough free space to write ..." where the OS says "No space left on device"
    assert text.startswith(f"cache folder {tiny_disk} cannot take ") and "space" in text and "\n" not in text
    assert not [p for p in tiny_disk.rglob("*") if ".tmp" in p.name]  # the partial entry was removed
    assert len(bags.scan(small_bags / "usb_plug")["finished"]) == 3  # and the bags are untouched


def test_a_checkpoint_written_on_a_full_disk_keeps_the_last_good_one(tiny_disk):
    torch = pytest.importorskip("torch", reason="checkpoints need the learning extra")
    from vital.models.config import save_atomically

    path = tiny_disk / "policy.pt"
    save_atomically({"kind": "vital_policy", "weights": torch.ones(10)}, path)
    with pytest.raises(OSError, match="No space left"):
        save_atomically({"kind": "vital_policy", "weights": torch.ones(2_000_000)}, path)  # 8 MB on 3 MiB
    assert torch.equal(torch.load(path, weights_only=True)["weights"], torch.ones(10))
    assert [p.name for p in tiny_disk.iterdir()] == ["policy.pt"]  # nothing half-written beside it
