"""Constants of the evaluation protocol that the command line needs before anything heavy loads."""

PADS = ("train", "test")  # the gel pads; trials run on "test" (the paper's pad swap) by default
CURVE_SEED = 5000  # first trial seed of curve rollouts (demos: 0.., `vital eval`: 1000..)
