"""ChunkQueue: which observation plans which goal, planning ahead in the background, bad settings."""

import threading
import time
from types import SimpleNamespace

import pytest
import torch

from vital.models.policies.chunking import ChunkQueue


class CountingPolicy:
    """Stands in for a policy: the chunk planned from tick s's observation holds 100 * s + j as its
    j-th goal, so every goal says which tick planned it. With ``gate``, plans after the first wait
    for it."""

    name = "counting"

    def __init__(self, horizon: int = 20) -> None:
        self.config = SimpleNamespace(horizon=horizon)
        self.gate: threading.Event | None = None
        self.plans = 0

    def observation_batch(self, obs: dict) -> int:
        return obs["tick"]

    def predict_chunk(self, tick: int) -> torch.Tensor:
        self.plans += 1
        if self.gate is not None and self.plans > 1:
            assert self.gate.wait(30)
        return (100.0 * tick + torch.arange(self.config.horizon, dtype=torch.float64))[None, :, None].repeat(1, 1, 4)


def planned_by(queue: ChunkQueue, ticks: int) -> list[tuple[int, int]]:
    """(planning tick, index in its chunk) of the goal for each tick."""
    goals = [queue({"tick": tick})[0] for tick in range(ticks)]
    return [(int(goal // 100), int(goal % 100)) for goal in goals]


@pytest.mark.parametrize("plan_ahead", [0, 1, 2, 7])
@pytest.mark.parametrize("background", [False, True])
def test_every_tick_gets_the_goal_planned_for_it(plan_ahead, background):
    queue = ChunkQueue(CountingPolicy(), execute=8, plan_ahead=plan_ahead, background=background)
    for _ in range(2):  # a second episode after reset starts over
        planned = planned_by(queue, 40)
        assert all(s + j == tick for tick, (s, j) in enumerate(planned))
        # by hand: the first chunk is planned at tick 0; the next ones plan_ahead ticks before tick 8k
        assert [s for s, _ in planned] == [0] * 8 + [8 * k - plan_ahead for k in range(1, 5) for _ in range(8)]
        queue.reset()


def test_ticks_in_between_do_not_wait_for_a_background_plan():
    policy = CountingPolicy()
    policy.gate = threading.Event()
    queue = ChunkQueue(policy, execute=8, plan_ahead=2, background=True)
    planned = planned_by(queue, 8)  # tick 6 starts the second plan, which waits for the gate
    assert policy.plans == 2 and planned[-1] == (0, 7)
    threading.Timer(0.2, policy.gate.set).start()
    start = time.monotonic()
    goal = queue({"tick": 8})[0]
    assert time.monotonic() - start >= 0.15  # tick 8 needs the plan, so it waited for it
    assert goal == 100 * 6 + 2 and queue.late_plans == 1


def test_bad_plan_ahead_is_rejected_with_the_range():
    with pytest.raises(ValueError, match="plan_ahead must be 0 to 7 ticks for counting executing 8 of 20 goals, got 8"):
        ChunkQueue(CountingPolicy(), execute=8, plan_ahead=8)
    with pytest.raises(ValueError, match="0 to 0 ticks .* executing 20 of 20 goals, got 2"):
        ChunkQueue(CountingPolicy(), execute=20, plan_ahead=2)
    with pytest.raises(ValueError, match="got -1"):
        ChunkQueue(CountingPolicy(), execute=8, plan_ahead=-1)

