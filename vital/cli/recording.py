"""`vital collect` (scripted episodes straight to bags) and `vital bags` (list and recover them)."""

from __future__ import annotations

import argparse
from pathlib import Path

from .common import camera_list, task_name


def _cmd_collect(args: argparse.Namespace) -> int:
    from ..io.collect import collect

    results = collect(args.task, args.episodes, Path(args.out), first_seed=args.seed, pad=args.pad,
                      height=args.height, width=args.width, cameras=args.cameras, dart_noise=args.dart_noise,
                      workers=args.workers, tactile_preview=args.tactile_preview)
    print(f"{args.task}: {sum(r['success'] for r in results)}/{len(results)} successful episodes under "
          f"{Path(args.out) / args.task}")
    return 0


def _cmd_bags(args: argparse.Namespace) -> int:
    from ..io import bags

    found = bags.scan(Path(args.root))
    for path in found["unfinished"]:
        if not args.recover:
            print(f"unfinished: {path} (cut short; --recover salvages the {bags.salvageable(path)} messages "
                  f"of its complete chunks)")
            continue
        try:
            print(f"recovered: {bags.recover(path)} ({bags.read_metadata(path)['message_count']} messages)")
        except bags.IncompleteEpisode as error:
            print(f"incomplete: {error}")
    damaged = 0
    for path in found["finished"] if args.check else ():
        if (reason := bags.damage(path)) is not None:
            print(f"damaged: {reason}")
            damaged += 1
    print(f"{len(found['finished'])} finished{f' ({damaged} damaged)' if args.check else ''}, "
          f"{len(found['unfinished'])} unfinished episode bags under {args.root}")
    return 1 if damaged else 0


def _cmd_bench_fuzz_bags(args: argparse.Namespace) -> int:
    import tempfile

    from ..bench.fuzz import fuzz_bags
    from ..io import bags
    from ..io.collect import collect
    from .common import print_json

    if args.bags:
        sources = bags.scan(Path(args.bags))["finished"]
        if not sources:
            raise SystemExit(f"vital bench fuzz-bags: no finished episode bags under {args.bags}")
    else:  # three real episodes, small images
        root = Path(tempfile.mkdtemp(prefix="vital_fuzz_sources_"))
        sources = [Path(r["path"]) for r in collect("usb_plug", 3, root, height=48, width=64, progress=False)]
    report = fuzz_bags(sources, args.copies, seed=args.seed, timeout_s=args.timeout)
    print_json(report)
    return 1 if report["findings"] else 0


def add_commands(sub, bench_sub) -> None:
    """collect, bags, and the bags' fuzz benchmark."""
    collect = sub.add_parser("collect", help="scripted episodes straight to bags, without ROS")
    collect.add_argument("--task", type=task_name, required=True)
    collect.add_argument("--episodes", type=int, required=True)
    collect.add_argument("--out", default="bags", help="bag root; episodes go to OUT/<task>/episode_NNNN (default: bags)")
    collect.add_argument("--seed", type=int, default=0, help="seed of the first episode; then +1 each (default: 0)")
    collect.add_argument("--pad", choices=("train", "test"), default="train", help="gel pad (default: train)")
    collect.add_argument("--height", type=int, default=240)
    collect.add_argument("--width", type=int, default=320)
    collect.add_argument("--cameras", type=camera_list, default=None,
                         help="comma-separated cameras to record, or 'none' for physics-only bags "
                              "(for the state modality; default: all six)")
    collect.add_argument("--dart-noise", type=float, default=0.0, metavar="M",
                         help="DART corrective noise: std (m) on the executed goals, the operator's goal "
                              "recorded as the label (default: 0, off)")
    collect.add_argument("--workers", type=int, default=1,
                         help="processes sharing the seeds; the episodes land in seed order (default: 1)")
    collect.add_argument("--no-tactile-preview", dest="tactile_preview", action="store_false",
                         help="leave the GelSight's rgb8 preview out of the bags (default: recorded, for viewers)")
    collect.set_defaults(func=_cmd_collect)
    bags = sub.add_parser("bags", help="list finished and unfinished episode bags; recover cut ones")
    bags.add_argument("root", nargs="?", default="bags")
    bags.add_argument("--recover", action="store_true", help="rewrite the complete chunks of cut episodes")
    bags.add_argument("--check", action="store_true",
                      help="read every message of every finished bag; name the damaged ones (exit 1 if any)")
    bags.set_defaults(func=_cmd_bags)
    fuzz = bench_sub.add_parser("fuzz-bags", help="mutated copies of real episode bags through the dataset loader, "
                                                  "recovery and replay's reader: counts by outcome (one JSON object)")
    fuzz.add_argument("--copies", type=int, default=500, help="mutated copies (default: 500)")
    fuzz.add_argument("--bags", default=None, help="episode bags to copy (default: three usb_plug episodes collected "
                                                   "at 48 x 64)")
    fuzz.add_argument("--seed", type=int, default=0)
    fuzz.add_argument("--timeout", type=float, default=120.0, help="s a copy may take before it counts as a hang")
    fuzz.set_defaults(func=_cmd_bench_fuzz_bags)
