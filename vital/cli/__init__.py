"""The `vital` command line, one module per command group: the lab (`lab`: demo, figure, the lab's
benchmarks), recording (`recording`: collect, bags), learning (`learning`: pretrain, tsne, train,
eval, curve, reproduce, the learning benchmarks) and interchange (`interchange`: export, import and
check LeRobotDatasets, view a bag). The commands that run the ROS graph (bringup,
bench graph, bench vr) are added by `vital_nodes.cli`, whose `main` is the installed `vital`; ``python -m
vital`` (what torchrun runs) has every command but those three. Each command imports what it needs
when it runs, so that ``vital --help`` and argument errors answer at once. Each one's --help
documents it."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from .. import train_alone
from . import interchange, lab, learning, recording

GROUPS = (lab.add_commands, recording.add_commands, learning.add_commands, interchange.add_commands)
#: top-level modules of the `learning` extra (pyproject.toml): without them only those commands fail
LEARNING_MODULES = ("torch", "diffusers", "sklearn", "scipy", "matplotlib", "tensorboard", "imageio", "imageio_ffmpeg")
#: those of the `interchange` extra (`vital export`, `import`, `check`, `view`)
INTERCHANGE_MODULES = ("pyarrow", "pandas", "imageio_ffmpeg")


def build_parser(extra: Sequence[Callable] = ()) -> argparse.ArgumentParser:
    """The parser of every group's commands; ``extra``: more ``add_commands(sub, bench_sub)``."""
    parser = argparse.ArgumentParser(prog="vital", description="VITaL Lab: visuo-tactile imitation learning.")
    sub = parser.add_subparsers(dest="command", required=True)
    bench = sub.add_parser("bench", help="benchmarks that print figures")
    bench_sub = bench.add_subparsers(dest="bench", required=True)
    for add_commands in (*GROUPS, *extra):
        add_commands(sub, bench_sub)
    return parser


def main(argv: list[str] | None = None, extra: Sequence[Callable] = ()) -> int:
    args = build_parser(extra).parse_args(argv)
    if getattr(args, "trains", False):
        train_alone()
    try:
        return args.func(args)
    except ValueError as error:
        print(f"vital: error: {error}", file=sys.stderr)
        return 2
    except OSError as error:  # a full or read-only disk, a folder gone: what, where, on one line
        print(f"vital: error: {error}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as error:
        if args.command in ("export", "import", "check", "view") and error.name in INTERCHANGE_MODULES:
            print(f"vital: error: `vital {args.command}` needs the interchange extra ({error.name} is not installed): "
                  f"pip install 'vital-lab[interchange]'", file=sys.stderr)
            return 2
        if error.name not in LEARNING_MODULES:
            raise
        print(f"vital: error: `vital {args.command}` needs the learning extra ({error.name} is not installed): "
              f"pip install 'vital-lab[learning]'", file=sys.stderr)
        return 2
