"""Data interchange: export and import LeRobotDatasets, check one, view an episode bag."""

from __future__ import annotations

import argparse
import sys

from .common import print_json


def _cmd_export_lerobot(args: argparse.Namespace) -> int:
    from ..interchange.export import export_lerobot

    print_json(export_lerobot(args.bags, args.out, fps=args.fps, video_codec=args.video_codec,
                              all_episodes=args.all))
    return 0


def _cmd_import_lerobot(args: argparse.Namespace) -> int:
    from ..interchange.importer import import_lerobot

    cameras = {}
    for pair in args.camera:
        theirs, _, ours = pair.partition("=")
        if not theirs or not ours:
            raise ValueError(f"--camera {pair!r}: THEIRS=OURS, e.g. --camera laptop=front")
        cameras[theirs] = ours
    report = import_lerobot(args.dataset, args.out, cameras=cameras, task=args.task)
    report["bags"] = len(report["bags"])
    print_json(report)
    return 0


def _cmd_check_lerobot(args: argparse.Namespace) -> int:
    from ..interchange.lerobot import validate

    problems = validate(args.dataset, decode_videos=not args.no_decode)
    for line in problems:
        print(line)
    count = f"{len(problems)} violation{'s' if len(problems) != 1 else ''}"
    print(f"{args.dataset}: {count if problems else 'LeRobotDataset v3.0, no violation'}", file=sys.stderr)
    return 1 if problems else 0


def _cmd_view(args: argparse.Namespace) -> int:
    from ..interchange.viewer import view

    print_json(view(args.bag, args.out))
    return 0


def _cmd_bench_interchange(args: argparse.Namespace) -> int:
    from ..bench.interchange import bench_interchange

    report = bench_interchange(args.bags, episodes=args.episodes, video_codec=args.video_codec, out=args.out)
    print_json(report)
    return 1 if report["violations"] or not all(report["equal_after_round_trip"].values()) else 0


def add_commands(sub, bench_sub) -> None:
    """export lerobot, import lerobot, check lerobot, view; the round trip's benchmark."""
    from ..interchange.video import CODECS

    export = sub.add_parser("export", help="episode bags to another format").add_subparsers(dest="format", required=True)
    lerobot = export.add_parser("lerobot", help="a LeRobotDataset v3.0 folder (parquet, one MP4 per camera)")
    lerobot.add_argument("--bags", required=True, help="episode bags (a task folder, or a root of them)")
    lerobot.add_argument("--out", required=True, help="the dataset folder (new or empty)")
    lerobot.add_argument("--fps", type=int, default=10, help="frames per second: 10 (every step), 5, 2 or 1 (default: 10)")
    lerobot.add_argument("--video-codec", choices=list(CODECS), default="libsvtav1",
                         help="camera videos' encoder (default: libsvtav1, LeRobot's)")
    lerobot.add_argument("--all", action="store_true",
                         help="every finished episode (default: only successful, complete ones)")
    lerobot.set_defaults(func=_cmd_export_lerobot)
    imports = sub.add_parser("import", help="another format to episode bags").add_subparsers(dest="format", required=True)
    lerobot = imports.add_parser("lerobot", help="a LeRobotDataset v3.0 folder to bags the trainer reads")
    lerobot.add_argument("dataset")
    lerobot.add_argument("--out", required=True, help="bag root; episodes go to OUT/<task>/episode_NNNN")
    lerobot.add_argument("--camera", action="append", default=[], metavar="THEIRS=OURS",
                         help="map the dataset's camera observation.images.THEIRS to our camera OURS (repeatable)")
    lerobot.add_argument("--task", default=None,
                         help="the bags' task where the dataset's episodes do not name one of ours (default: imported)")
    lerobot.set_defaults(func=_cmd_import_lerobot)
    check = sub.add_parser("check", help="check a folder against a format").add_subparsers(dest="format", required=True)
    lerobot = check.add_parser("lerobot", help="a LeRobotDataset v3.0 folder: each violation on a line (exit 1 if any)")
    lerobot.add_argument("dataset")
    lerobot.add_argument("--no-decode", action="store_true", help="leave the videos' frame counts unchecked (faster)")
    lerobot.set_defaults(func=_cmd_check_lerobot)
    viewer = sub.add_parser("view", help="an episode bag for a person: the cameras, the GelSight and the state "
                                         "and goal over time, as an HTML page with a scrubber or an MP4")
    viewer.add_argument("bag", help="an episode bag folder")
    viewer.add_argument("--out", default=None, help="FILE.html or FILE.mp4 (default: <bag>.html beside the bag)")
    viewer.set_defaults(func=_cmd_view)
    bench = bench_sub.add_parser("interchange", help="bags -> LeRobotDataset -> bags: times, sizes, what the round "
                                                     "trip changes (one JSON object)")
    bench.add_argument("--bags", required=True, help="episode bags (the first successful ones are used)")
    bench.add_argument("--episodes", type=int, default=5, help="episodes (default: 5)")
    bench.add_argument("--video-codec", choices=list(CODECS), default="libsvtav1")
    bench.add_argument("--out", default=None, help="keep the dataset and the imported bags here (default: a "
                                                   "temporary folder, removed)")
    bench.set_defaults(func=_cmd_bench_interchange)
