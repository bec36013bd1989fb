"""Executing predicted goal chunks from a queue, optionally planning the next chunk ahead.

A policy that executes ``execute`` goals of each chunk (Diffusion Policy: 8 of 20) re-plans once
every ``execute`` ticks, and that tick takes the whole re-plan. With ``plan_ahead = d`` the next
chunk is planned from the observation ``d`` ticks before the queue runs out, and its first ``d``
goals, meant for ticks the old chunk still covers, are skipped: Diffusion Policy's own latency
compensation on the real robot, which drops the predicted actions whose time has passed. With
``background`` the plan runs on a worker thread (torch releases the GIL), so the ticks in between
only pop queued goals; the tick that needs the plan waits for it if it is late (counted in
``late_plans``). Which observation plans which goals depends only on the tick count, so planning
in the background or in the foreground gives the same goals.
"""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np


class ChunkQueue:
    """Goals for one tick at a time from ``policy``'s chunks (``observation_batch`` + ``predict_chunk``)."""

    def __init__(self, policy, execute: int, plan_ahead: int = 0, background: bool = False) -> None:
        horizon = policy.config.horizon
        if not 0 <= plan_ahead < execute or plan_ahead > horizon - execute:
            raise ValueError(f"plan_ahead must be 0 to {min(execute - 1, horizon - execute)} ticks for "
                             f"{policy.name} executing {execute} of {horizon} goals, got {plan_ahead}")
        self.policy, self.execute, self.plan_ahead = policy, execute, plan_ahead
        self._worker = ThreadPoolExecutor(1, thread_name_prefix="plan-ahead") if background and plan_ahead else None
        self._pending: Future | np.ndarray | None = None
        self._queue: list[np.ndarray] = []
        self.late_plans = 0

    def reset(self) -> None:
        """A new episode: drop queued goals and any plan in flight."""
        if isinstance(self._pending, Future):
            self._pending.result()  # a running plan cannot be cancelled; let it finish unused
        self._pending, self._queue = None, []

    def _chunk(self, batch: dict) -> np.ndarray:
        return self.policy.predict_chunk(batch)[0].cpu().numpy()

    def __call__(self, obs: dict) -> np.ndarray:
        if not self._queue:
            if self._pending is None:  # an episode's first tick, or no planning ahead
                self._queue = list(self._chunk(self.policy.observation_batch(obs))[: self.execute])
            else:
                if isinstance(self._pending, Future):
                    self.late_plans += not self._pending.done()
                    chunk = self._pending.result()
                else:
                    chunk = self._pending
                self._pending = None
                self._queue = list(chunk[self.plan_ahead: self.plan_ahead + self.execute])
        if self.plan_ahead and len(self._queue) == self.plan_ahead:
            batch = self.policy.observation_batch(obs)  # here, so that the worker never sees obs change
            self._pending = self._worker.submit(self._chunk, batch) if self._worker else self._chunk(batch)
        return self._queue.pop(0)
