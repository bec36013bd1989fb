"""Constants of the evaluation protocol that the command line needs before anything heavy loads."""

PADS = ("train", "test")  # the gel pads; trials run on "test" (the paper's pad swap) by default
CURVE_SEED = 5000  # first trial seed of curve rollouts (demos: 0.., `vital eval`: 1000..)
# which checkpoint a run with rollout checks keeps (`vital.eval.curves.kept_point`): the highest
# rollout success (the later step on a tie), or the last step's weights
KEEP_RULES = ("best", "last")
