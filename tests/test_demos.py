"""Demonstrations a policy can learn from: the scripted operators' trigger, DART noise in `vital
collect`, physics-only bags for the state modality, idle starts trimmed. All on the real lab and real
bags."""

import numpy as np
import pytest

from sim_bridge import Lab, LabConfig
from sim_bridge.operators import make_operator
from vital.io import bags
from vital.io import topics as t
from vital.io.collect import collect, record_episode
from vital.data.dataset import Episode, Preprocessing, load_episodes, trim_idle_start
from vital.training.train import make_config


@pytest.fixture(scope="module")
def lab():
    with Lab(LabConfig(render=False, tactile=False)) as lab:
        yield lab


def _grasp(lab, task: str, seed: int) -> dict:
    """Run the operator until it lifts: its width goals, the hand's height when the pull began and
    when it lifted."""
    lab.reset(task, seed)
    operator = make_operator(task, seed)
    widths, pull_z = [], None
    while operator.phase != "lift":
        state = lab.privileged_state()
        goal = operator.act(state)
        if pull_z is None and widths and goal[3] < widths[-1] - 1e-9:
            pull_z = float(state["ee_pos"][2])
        widths.append(float(goal[3]))
        lab.step(goal)
        assert len(widths) < 300, "the operator never lifted"
    return {"widths": np.array(widths), "operator": operator, "pull_z": pull_z,
            "final_z": float(lab.privileged_state()["ee_pos"][2])}


@pytest.mark.parametrize("task", ["usb_plug", "cube_stack"])
def test_the_gripper_closes_like_a_trigger_at_a_per_episode_speed_and_lead(lab, task):
    """No frame jumps from open to closed: the width goal falls at most a stroke / trigger_frames per
    frame, over several frames; the pull starts while the hand is still above the grasp height, and
    the speed and lead differ from seed to seed."""
    ramps, leads = [], []
    for seed in range(4):
        run = _grasp(lab, task, seed)
        operator, widths = run["operator"], run["widths"]
        fall = -np.diff(widths)
        assert fall.max() <= operator.stroke / operator.style.trigger_frames + 1e-9
        closing = np.flatnonzero((widths > 1e-9) & (widths < operator.stroke - 1e-9))  # part-way frames
        assert len(closing) >= 1 and widths[-1] == 0.0
        ramps.append(len(closing))
        leads.append(run["pull_z"] - run["final_z"])
        assert run["pull_z"] > run["final_z"]  # the pull began before the hand settled on the grasp
    assert len(set(ramps)) > 1 and np.ptp(leads) > 0.0005


def test_operator_styles_keep_their_motion_draws(lab):
    """The trigger's draws come after the motion's: each seed's speed, tremor, miss and pauses are those
    it had before triggers existed (seed 3, as recorded then)."""
    style = make_operator("cube_stack", 3).style
    rng = np.random.default_rng(3)
    assert style.speed == rng.uniform(0.005, 0.009) and style.tremor == rng.uniform(0.0001, 0.0003)
    assert 3.0 <= style.trigger_frames <= 9.0 and 0.0015 <= style.grasp_lead <= 0.008


class _Executed:
    """The real lab, noting the goal each step executes (what DART's noise changes)."""

    def __init__(self, lab):
        self.lab, self.goals = lab, []

    def __getattr__(self, name):
        return getattr(self.lab, name)

    def step(self, goal):
        self.goals.append(np.array(goal, dtype=float))
        return self.lab.step(goal)


@pytest.mark.parametrize("noise", [0.0, 0.004])
def test_dart_noise_moves_the_executed_goals_and_records_the_operators(lab, tmp_path, noise):
    from vital.data.dataset import decode_bag

    spy = _Executed(lab)
    result = record_episode(spy, tmp_path / "episode", "cube_stack", 5, dart_noise=noise)
    recorded = decode_bag(tmp_path / "episode", Preprocessing(cameras=(), tactile=False))["goal"]
    executed = np.array(spy.goals)
    assert len(executed) == result["steps"] == len(recorded)
    error = executed - recorded
    np.testing.assert_allclose(error[:, 3], 0.0, atol=1e-6)  # the width is never perturbed
    if noise:
        assert np.std(error[:, :3]) == pytest.approx(noise, rel=0.15)
        assert bags.read_metadata(tmp_path / "episode")["custom_data"]["dart_noise"] == str(noise)
    else:
        np.testing.assert_allclose(error, 0.0, atol=1e-6)  # float32 in the bag
        assert "dart_noise" not in bags.read_metadata(tmp_path / "episode")["custom_data"]
    with pytest.raises(ValueError, match="dart_noise must be a finite std"):
        record_episode(lab, tmp_path / "bad", "cube_stack", 5, dart_noise=float("nan"))


def test_physics_only_bags_feed_the_state_modality_and_are_skipped_by_vision(tmp_path, capsys):
    """`vital collect --cameras none`: no camera topic in the bag; the state modality's preprocessing
    reads neither cameras nor touch, and a camera policy's skips the bag, named."""
    (result,) = collect("cube_stack", 1, tmp_path, first_seed=2, cameras=(), progress=False)
    meta = bags.read_metadata(result["path"])
    topics = {x["topic_metadata"]["name"] for x in meta["topics_with_message_count"]}
    assert not any(topic.startswith("/camera/") for topic in topics) and t.OBJECT_POSES in topics

    state = Preprocessing.of(make_config("act", "cpu", "state"))
    assert state.cameras == () and not state.tactile and state.objects
    (episode,) = load_episodes(tmp_path, state, tmp_path / "cache")
    assert episode.images.shape[1] == 0 and episode.tactile.size == 0 and episode.objects.shape[1:] == (2, 7)
    with pytest.raises(ValueError, match="no usable episode bags"):
        load_episodes(tmp_path, Preprocessing.of(make_config("act", "cpu", "vision")), tmp_path / "cache")
    assert "no messages on /camera/wrist/" in capsys.readouterr().err


def _episode(goal: np.ndarray) -> Episode:
    n = len(goal)
    return Episode(name="hand-made", facts={}, images=np.arange(n).reshape(n, 1, 1, 1, 1).astype(np.uint8),
                   tactile=np.zeros((n, 1, 1, 3), np.float16), state=goal.astype(np.float32),
                   goal=goal.astype(np.float32), objects=np.arange(n * 7, dtype=np.float32).reshape(n, 1, 7))


def test_idle_start_is_trimmed_to_the_frames_kept():
    goal = np.zeros((12, 4))
    goal[:, 3] = 0.08
    goal[6:, 0] = np.linspace(0.01, 0.05, 6)  # waits 6 frames (with sub-mm tremor), then moves
    goal[:6, 1] = [0, 2e-4, -3e-4, 1e-4, 0, 5e-4]
    trimmed = trim_idle_start(_episode(goal), keep=2)
    assert len(trimmed) == 8 and trimmed.images[0, 0, 0, 0, 0] == 4 and trimmed.objects[0, 0, 0] == 4 * 7
    np.testing.assert_array_equal(trimmed.goal, goal[4:].astype(np.float32))
    assert len(trim_idle_start(_episode(goal), keep=10)) == 12
    assert len(trim_idle_start(_episode(goal[5:]), keep=2)) == 7  # already moving within the kept frames


def test_training_trims_idle_starts_unless_told_not_to():
    config = make_config("act", "cpu", "state")
    assert config.idle_frames == 2
    assert make_config("act", "cpu", "state", overrides=["idle_frames=-1"]).idle_frames == -1
    with pytest.raises(ValueError, match="idle_frames must be >= -1"):
        make_config("act", "cpu", "state", overrides=["idle_frames=-2"])
