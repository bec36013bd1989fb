"""Judging what was learnt: the paper's rollout protocol (`evaluate`), learning curves from rollouts
(`curves`), the paper's grid (`reproduce`, `claims`), `vital demo` (`demo`), figures, t-SNE and
trial videos. Imports vital.training and below."""
