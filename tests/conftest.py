"""Test-wide setup: headless rendering, chosen before anything imports mujoco; no node outlives its test."""

import os
import subprocess

import pytest

import vital

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
vital.train_alone()  # the tests' own training has the machine to itself; the processes they start wait passively

# every test run talks DDS on its own domain, so parallel runs (and other users) never cross-talk
os.environ["ROS_DOMAIN_ID"] = str(1 + os.getpid() % 100)


@pytest.fixture(scope="session")
def small_bags(tmp_path_factory):
    """Three real usb_plug episode bags from `vital collect` (48 x 64 cameras, full-size tactile)."""
    from vital.io.collect import collect

    root = tmp_path_factory.mktemp("bags")
    collect("usb_plug", 3, root, first_seed=20, height=48, width=64, progress=False)
    return root


TINY_ACT = ["cameras=wrist,front", "image_size=32x48", "tactile_size=32x48", "hidden_dim=64", "feedforward_dim=128",
            "encoder_layers=1", "decoder_layers=1", "heads=4", "horizon=10"]
TINY_DIFFUSION = ["cameras=wrist,front", "image_size=32x48", "tactile_size=32x48", "down_dims=32,64",
                  "step_embed_dim=32", "horizon=8", "n_action_steps=4", "warmup_steps=1"]


def _tiny_checkpoint(name: str, overrides: list[str], bags, tmp_path_factory):
    from vital.training.train import make_config, train

    root = tmp_path_factory.mktemp(f"tiny_{name}")
    checkpoint = root / f"{name}.pt"
    overrides = overrides + ["steps=3", "val_every=3", "val_samples=4", "threads=1"]
    train(name, bags, make_config(name, "cpu", "visuotactile", overrides=overrides), checkpoint,
          cache_dir=root / "cache", progress=False, log=lambda *a: None)
    return checkpoint


@pytest.fixture(scope="session")
def tiny_act(small_bags, tmp_path_factory):
    """A visuotactile ACT checkpoint (wrist and front cameras, 32 x 48 inputs, one layer each way)
    trained for 3 steps on small_bags: seconds, and enough to act."""
    return _tiny_checkpoint("act", TINY_ACT, small_bags, tmp_path_factory)


@pytest.fixture(scope="session")
def tiny_diffusion(small_bags, tmp_path_factory):
    """A visuotactile Diffusion Policy checkpoint of the same inputs (horizon 8, executing 4)."""
    return _tiny_checkpoint("diffusion", TINY_DIFFUSION, small_bags, tmp_path_factory)


@pytest.fixture(autouse=True)
def _no_leftover_processes():
    from ros_procs import kill_leftovers

    yield
    kill_leftovers()


@pytest.fixture
def tiny_disk(tmp_path):
    """A 3 MiB tmpfs (needs root, as here and in CI)."""
    mount = tmp_path / "disk"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=3m", "tmpfs", str(mount)], capture_output=True, text=True)
    if done.returncode:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")
    yield mount
    subprocess.run(["umount", str(mount)], check=True)


@pytest.fixture
def read_only_disk(tmp_path):
    """``(mount, fill)``: a 64 MiB tmpfs; ``fill(copy_into)`` writes into it with ``copy_into(mount)``
    and remounts it read-only (root can write to any folder it chmods; a read-only mount it cannot)."""
    mount = tmp_path / "ro"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64m", "tmpfs", str(mount)], capture_output=True, text=True)
    if done.returncode:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")

    def fill(copy_into) -> None:
        copy_into(mount)
        subprocess.run(["mount", "-o", "remount,ro", str(mount)], check=True)
    yield mount, fill
    subprocess.run(["umount", str(mount)], check=True)

