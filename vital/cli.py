"""The `vital` command line. Subcommands grow with the project; each one's --help documents it."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

from . import train_alone


def _print_json(obj: dict) -> None:
    print(json.dumps(obj, indent=2))


def _cmd_demo(args: argparse.Namespace) -> int:
    from .demo import end_to_end, run_demo

    run_demo(Path(args.out), tasks=args.task, seed=args.seed)
    if not args.scripted_only:
        end_to_end(Path(args.out), recipe=args.recipe, episodes=args.episodes, trials=args.trials)
    return 0


def _cmd_bench_sim(args: argparse.Namespace) -> int:
    from .bench import bench_sim

    result = bench_sim(args.task, height=args.height, width=args.width, seed=args.seed)
    if args.json:
        _print_json(result)
    else:
        print(f"{args.task}: physics {result['physics_rtf']:.1f}x real time, with six cameras "
              f"{result['sensors_rtf']:.1f}x; {result['ms_per_camera_frame']:.2f} ms per camera frame; per 1 kHz tick "
              f"controller {result['us_per_tick_controller']:.0f} us, physics {result['us_per_tick_physics']:.0f} us")
    return 0


def _cmd_bench_operators(args: argparse.Namespace) -> int:
    from .bench import bench_operators

    tasks = args.task or (["usb_plug"] if args.blind else _task_names())
    result = bench_operators(tasks, args.episodes, first_seed=args.first_seed, goal_noise=args.noise,
                             blind=args.blind)
    if args.json:
        _print_json(result)
    else:
        for task, r in result.items():
            print(f"{task}: success {r['success_rate']:.2f} over {r['episodes']} episodes, "
                  f"mean length {r['mean_length']:.0f} steps")
    return 0


def _cmd_bench_gelsight(args: argparse.Namespace) -> int:
    from .bench import bench_gelsight

    result = bench_gelsight(args.task, pad=args.pad, one_core=not args.all_cores)
    if args.json:
        _print_json(result)
    else:
        print(f"GelSight: {result['ms_per_frame']:.2f} ms per frame (p95 {result['p95_ms']:.2f}) "
              f"over {result['frames']} frames of {args.task}")
    return 0


def _cmd_bench_workspace(args: argparse.Namespace) -> int:
    from .bench import bench_workspace

    result = bench_workspace(args.low, args.high, task=args.task, bags=args.bags)
    if args.json:
        _print_json(result)
    else:
        print(f"workspace {result['low']} .. {result['high']}: worst hold error {result['worst_error_mm']:.2f} mm")
        for corner in result["corners"]:
            print(f"  {corner['corner']}: max error {corner['max_error_mm']:.2f} mm, "
                  f"peak to peak {corner['peak_to_peak_mm']:.2f} mm")
        if "demo_goals" in result:
            goals = result["demo_goals"]
            print(f"demo goals ({goals['episodes']} episodes): {goals['low']} .. {goals['high']}")
    return 0


def _cmd_figure_gelsight(args: argparse.Namespace) -> int:
    from .figures import gelsight_figure

    print(gelsight_figure(Path(args.out), seed=args.seed))
    return 0


# --- learning ------------------------------------------------------------------------------------

def _first_process() -> bool:
    """False in a torchrun job's other processes, so that a result is printed once."""
    return os.environ.get("RANK", "0") == "0"


def _cmd_pretrain(args: argparse.Namespace) -> int:
    from .pretrain import make_config, pretrain

    overrides = list(args.set or [])
    if args.steps is not None:
        overrides.append(f"steps={args.steps}")
    if args.init_weights:
        overrides.append(f"init_weights={args.init_weights}")
    metrics = pretrain(Path(args.bags), make_config(args.profile, overrides), Path(args.out),
                       cache_dir=Path(args.cache) if args.cache else None, device=args.device,
                       loader_workers=args.loader_workers)
    if _first_process():
        print(f"retrieval top-1 (tactile -> camera among {1 / metrics['chance']:.0f}): "
              f"{metrics['retrieval_top1_before']:.3f} before, {metrics['retrieval_top1_after']:.3f} after; "
              f"encoders in {args.out}")
    return 0


def _cmd_tsne(args: argparse.Namespace) -> int:
    from .tsne import tsne_figure

    print(tsne_figure(Path(args.bags), Path(args.encoders), Path(args.out), camera=args.camera,
                      episode=args.episode, cache_dir=Path(args.cache) if args.cache else None))
    return 0


def _cmd_bench_pretrain(args: argparse.Namespace) -> int:
    from .bench import bench_pretrain

    _print_json(bench_pretrain(Path(args.bags), args.profile, steps=args.steps, overrides=args.set,
                               cache_dir=Path(args.cache) if args.cache else None, device=args.device))
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    from .train import make_config, recorded_task, train

    overrides = list(args.set or [])
    if args.steps is not None:
        overrides.append(f"steps={args.steps}")
    config = make_config(args.policy, args.profile, args.modality, args.encoders, overrides)
    rollouts = None
    if args.eval_every:
        from .curves import RolloutCheck

        task = args.eval_task or recorded_task(Path(args.bags))
        rollouts = RolloutCheck(task=task, every=args.eval_every, trials=args.eval_trials, noise=args.eval_noise,
                                pad=args.eval_pad, workers=args.eval_workers)
    metrics = train(args.policy, Path(args.bags), config, Path(args.out), cache_dir=Path(args.cache) if args.cache else None,
                    device=args.device, rollouts=rollouts, loader_workers=args.loader_workers,
                    tensorboard=not args.no_tensorboard, keep_snapshots=args.keep_snapshots)
    if _first_process():
        if rollouts is not None:
            print(f"{args.policy} ({args.modality}): best rollout success {metrics.get('best_success_rate', 0.0):.2f} "
                  f"at step {metrics.get('best_step')}; checkpoint {args.out}, curve {metrics.get('curve')}")
        else:
            print(f"{args.policy} ({args.modality}): best validation loss {metrics.get('best_val_loss', float('nan')):.4f} "
                  f"at step {metrics.get('best_step')}; checkpoint {args.out}")
    return 0


def _cmd_bench_train(args: argparse.Namespace) -> int:
    from .bench import bench_train

    result = bench_train(Path(args.bags), args.policy, args.profile, args.modality, steps=args.steps,
                         encoders=None if args.encoders == "none" else args.encoders, overrides=args.set,
                         cache_dir=Path(args.cache) if args.cache else None, device=args.device)
    if args.json:
        _print_json(result)
    else:
        stages = ", ".join(f"{k} {v:.0f} ms" for k, v in result["stages_ms"].items())
        gpu = "" if result["loop_samples_per_second"] is None else (
            f" (training loop {result['loop_samples_per_second']:.1f})")
        gpu += "" if result["peak_gpu_memory_mb"] is None else f", peak GPU memory {result['peak_gpu_memory_mb']:.0f} MiB"
        print(f"{args.policy} {args.profile} on {result['device']}: {result['ms_per_step']:.0f} ms per step ({stages}); "
              f"{result['samples_per_second']:.1f} samples/s{gpu}, peak RSS {result['peak_rss_mb']:.0f} MB; "
              f"OpenMP waits {result['omp_wait_policy']}")
    return 0


def _cmd_bench_policy(args: argparse.Namespace) -> int:
    from .bench import bench_policy

    result = bench_policy(Path(args.policy), steps=args.steps, threads=args.threads, plan_ahead=args.plan_ahead,
                          device=args.device)
    if args.json:
        _print_json(result)
    else:
        print(f"{result['policy']} ({result['modality']}) on {result['device']}: p50 {result['p50_ms']:.1f} ms, "
              f"p95 {result['p95_ms']:.1f} ms per step")
    return 0


def _cmd_eval(args: argparse.Namespace) -> int:
    from .evaluate import evaluate

    try:
        video_seeds = [int(seed) for seed in args.video_seeds.split(",")] if args.video_seeds else None
    except ValueError:
        raise ValueError(f"--video-seeds takes trial seeds separated by commas (1000,1003), got {args.video_seeds!r}") from None
    result = evaluate(Path(args.policy), args.task, trials=args.trials, noise=args.noise, pad=args.pad,
                      first_seed=args.first_seed, workers=args.workers,
                      video_dir=Path(args.video) if args.video else None, video_seeds=video_seeds,
                      plan_ahead=args.plan_ahead, device=args.device, overrides=tuple(args.set))
    if args.json:
        _print_json(result)
    else:
        low, high = result["wilson_95"]
        print(f"{args.task}: success {result['success_rate']:.2f} [{low:.2f}, {high:.2f}] over {result['trials']} "
              f"trials, mean length {result['mean_episode_length']:.0f}, strain median {result['strain_median']:.3f} px")
        reached = ", ".join(f"{stage} {count} (mean step {result['milestone_mean_step'].get(stage, 0):.0f})"
                            for stage, count in result["milestones"].items() if count)
        if reached:
            print(f"reached: {reached}")
        for trial in result["per_trial"]:
            if trial["video"]:
                print(f"seed {trial['seed']}: {trial['video']}")
    return 0


def _cmd_reproduce(args: argparse.Namespace) -> int:
    import shlex

    from .reproduce import cells, default_runs, reproduce, write_report

    split = lambda text: [x for x in text.split(",") if x]  # noqa: E731
    grid = cells(split(args.policies), split(args.modalities), split(args.encoders))
    command = "vital " + " ".join(shlex.quote(a) for a in sys.argv[1:] if a != "--report-only")
    if args.report_only:
        runs = Path(args.runs) if args.runs else default_runs(args.task, args.profile)
        print(f"report: {write_report(args.task, args.profile, Path(args.docs), command, runs)}")
        return 0
    results = reproduce(args.task, args.profile, bags=Path(args.bags), runs=Path(args.runs) if args.runs else None,
                        docs=Path(args.docs), episodes=args.episodes, trials=args.trials, noise=args.noise,
                        pad=args.pad, max_steps=args.max_steps, workers=args.workers, grid=grid,
                        pretrain_overrides=args.pretrain_set, train_overrides=args.train_set,
                        cache_dir=Path(args.cache) if args.cache else None, video=not args.no_video,
                        command=command, device=args.device, eval_every=args.eval_every, eval_trials=args.eval_trials)
    for name, result in results.items():
        low, high = result["wilson_95"]
        print(f"{name:28s} success {result['success_rate']:.2f} [{low:.2f}, {high:.2f}], "
              f"strain median {result['strain_median']:.3f} px")
    print(f"report: {Path(args.docs) / f'{args.task}_{args.profile}.md'}")
    return 0


def _add_device(parser, loader: bool = False) -> None:
    parser.add_argument("--device", default="auto", metavar="auto|cpu|cuda|cuda:N",
                        help="where to run (default auto: CUDA when available, else the CPU)")
    if loader:
        parser.add_argument("--loader-workers", type=int, metavar="N",
                            help="DataLoader worker processes (default: 0 on the CPU, up to 8 on CUDA)")


def _add_learning_commands(sub, bench_sub) -> None:
    pre = sub.add_parser("pretrain", help="VITaL visuo-tactile contrastive pretraining of the encoders")
    pre.add_argument("--bags", required=True, help="folder of episode bags (searched recursively)")
    pre.add_argument("--profile", choices=["cpu", "paper"], default="cpu")
    pre.add_argument("--out", required=True, help="encoders checkpoint to write (metrics.json goes beside it)")
    pre.add_argument("--steps", type=int, help="optimisation steps (overrides the profile)")
    pre.add_argument("--init-weights", help="torchvision resnet18 state dict to initialise both encoders")
    pre.add_argument("--set", action="append", metavar="KEY=VALUE", help="override any profile value (repeatable)")
    pre.add_argument("--cache", help="episode cache folder (default: $VITAL_CACHE or ~/.cache/vital)")
    _add_device(pre, loader=True)
    pre.set_defaults(func=_cmd_pretrain, trains=True)

    tsne = sub.add_parser("tsne", help="t-SNE of a validation demo's latents before and after pretraining")
    tsne.add_argument("--bags", required=True)
    tsne.add_argument("--encoders", required=True)
    tsne.add_argument("--out", required=True, help="PNG to write")
    tsne.add_argument("--camera", default="front")
    tsne.add_argument("--episode", type=int, default=0, help="which validation demo (default: the first)")
    tsne.add_argument("--cache")
    tsne.set_defaults(func=_cmd_tsne)

    tr = sub.add_parser("train", help="train ACT or Diffusion Policy on episode bags")
    tr.add_argument("policy", choices=["act", "diffusion"])
    tr.add_argument("--bags", required=True)
    tr.add_argument("--modality", choices=["vision", "visuotactile", "tactile", "state"], required=True,
                    help="state: EE, gripper and the objects' poses (sim-only baseline, no images)")
    tr.add_argument("--encoders", default="none", help="a `vital pretrain` file, or none for random encoders")
    tr.add_argument("--profile", choices=["cpu", "paper"], default="cpu")
    tr.add_argument("--out", required=True, help="best checkpoint (the resume state and a CSV log go beside it)")
    tr.add_argument("--steps", type=int)
    tr.add_argument("--set", action="append", metavar="KEY=VALUE", help="override any profile value (repeatable)")
    tr.add_argument("--cache")
    _add_device(tr, loader=True)
    tr.add_argument("--eval-every", type=int, metavar="N",
                    help="roll the policy out in the lab every N steps (and at the end); keep the checkpoint with "
                    "the highest success; curve in OUT.curve.csv / .png")
    tr.add_argument("--eval-trials", type=int, default=20, metavar="K", help="trials per rollout check (default: 20)")
    tr.add_argument("--eval-task", type=_task, help="task to roll out in (default: the one the bags record)")
    tr.add_argument("--eval-noise", type=float, default=0.0025, help="goal noise std (m) of the checks (paper: 0.0025)")
    tr.add_argument("--eval-pad", choices=["train", "test"], default="test")
    tr.add_argument("--eval-workers", type=int, default=2, help="rollout worker processes")
    tr.add_argument("--keep-snapshots", action="store_true",
                    help="keep every rolled-out checkpoint (OUT stem.stepNNNNNNN.pt), not only the best")
    tr.add_argument("--no-tensorboard", action="store_true", help="do not write TensorBoard event files (OUT.tb/)")
    tr.set_defaults(func=_cmd_train, trains=True)

    ev = sub.add_parser("eval", help="success rate of a trained policy in the lab (the paper's protocol)")
    ev.add_argument("--policy", required=True)
    ev.add_argument("--task", type=_task, required=True)
    ev.add_argument("--trials", type=int, default=20)
    ev.add_argument("--noise", type=float, default=0.0025, help="std (m) of the goal noise (paper: 0.0025)")
    ev.add_argument("--pad", choices=["train", "test"], default="test")
    ev.add_argument("--first-seed", type=int, default=1000, help="trial seeds start here (demos use 0..)")
    ev.add_argument("--workers", type=int, default=2)
    ev.add_argument("--video", metavar="DIR", help="film chosen trials: MP4s of the six cameras and the GelSight here")
    ev.add_argument("--video-seeds", metavar="SEEDS", help="trial seeds to film, e.g. 1000,1003 (default: the first trial's)")
    ev.add_argument("--plan-ahead", type=int, default=0, metavar="TICKS",
                    help="plan queued chunks (DP) this many ticks ahead, as policy_node does (its default: 2)")
    ev.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="change a deployment setting of the checkpoint (repeatable): ACT ensembling, ensemble_k; "
                         "DP n_action_steps, inference_steps, sampler")
    ev.add_argument("--json", action="store_true")
    _add_device(ev)
    ev.set_defaults(func=_cmd_eval)

    from .curves import add_curve_parser

    add_curve_parser(sub)

    rep = sub.add_parser("reproduce", help="the paper's grid for one task: demos, pretraining, ACT + DP x "
                         "modalities x encoders, evaluation, docs/results/<task>_<profile>.md (resumable)")
    rep.add_argument("--task", type=_task, required=True)
    rep.add_argument("--profile", choices=["cpu", "paper"], default="cpu")
    rep.add_argument("--bags", default="bags", help="demos are reused from / collected into BAGS/<task>")
    rep.add_argument("--episodes", type=int, default=100, help="demonstrations to have (paper: 100)")
    rep.add_argument("--runs", help="demos' encoders, checkpoints and videos (default runs/reproduce/<task>_<profile>); "
                     "the cells' records go to DOCS/<task>_<profile>.json")
    rep.add_argument("--docs", default="docs/results", help="where the report, its JSON and its chart go")
    rep.add_argument("--policies", default="act,diffusion")
    rep.add_argument("--modalities", default="vision,visuotactile,tactile")
    rep.add_argument("--encoders", default="random,vital")
    rep.add_argument("--trials", type=int, default=20)
    rep.add_argument("--noise", type=float, default=0.0025)
    rep.add_argument("--pad", choices=["train", "test"], default="test")
    rep.add_argument("--max-steps", type=int, default=300)
    rep.add_argument("--workers", type=int, default=2, help="evaluation worker processes")
    rep.add_argument("--pretrain-set", action="append", metavar="KEY=VALUE", help="override a pretraining value")
    rep.add_argument("--train-set", action="append", metavar="KEY=VALUE",
                     help="override a policy value in every cell; act:KEY=VALUE or diffusion:KEY=VALUE for one policy")
    rep.add_argument("--no-video", action="store_true", help="do not film the first trial of each cell")
    rep.add_argument("--report-only", action="store_true", help="rewrite the report from the finished cells; run nothing")
    rep.add_argument("--cache")
    rep.add_argument("--eval-every", type=int, metavar="N",
                     help="rollout checks every N training steps, the kept checkpoint being the most successful "
                     "(default: a quarter of the steps; 0: none, keep the lowest validation loss)")
    rep.add_argument("--eval-trials", type=int, default=10, metavar="K", help="trials per rollout check (default: 10)")
    _add_device(rep)
    rep.set_defaults(func=_cmd_reproduce, trains=True)

    pol = bench_sub.add_parser("policy", help="inference latency per control step of a trained policy")
    pol.add_argument("--policy", required=True, help="policy checkpoint")
    pol.add_argument("--steps", type=int, default=60)
    pol.add_argument("--threads", type=int, default=1, help="torch threads (policy_node's default: 1)")
    pol.add_argument("--plan-ahead", type=int, default=0,
                     help="plan queued chunks this many ticks ahead on a worker thread, as policy_node does")
    pol.add_argument("--json", action="store_true")
    _add_device(pol)
    pol.set_defaults(func=_cmd_bench_policy)

    btr = bench_sub.add_parser("train", help="a policy's training step split into stages, samples/s, peak memory")
    btr.add_argument("policy", choices=["act", "diffusion"])
    btr.add_argument("--bags", required=True)
    btr.add_argument("--profile", choices=["cpu", "paper"], default="cpu")
    btr.add_argument("--modality", choices=["vision", "visuotactile", "tactile", "state"], default="visuotactile")
    btr.add_argument("--encoders", default="none")
    btr.add_argument("--steps", type=int, default=5, help="timed steps (after one warm-up step)")
    btr.add_argument("--set", action="append", metavar="KEY=VALUE")
    btr.add_argument("--cache")
    btr.add_argument("--json", action="store_true")
    _add_device(btr)
    btr.set_defaults(func=_cmd_bench_train, trains=True)

    bench = bench_sub.add_parser("pretrain", help="pretraining images/s, peak memory, dataloader samples/s")
    bench.add_argument("--bags", required=True)
    bench.add_argument("--profile", choices=["cpu", "paper"], default="cpu")
    bench.add_argument("--steps", type=int, default=10)
    bench.add_argument("--set", action="append", metavar="KEY=VALUE")
    bench.add_argument("--cache")
    bench.add_argument("--json", action="store_true", help="accepted for symmetry: the output is always one JSON object")
    _add_device(bench)
    bench.set_defaults(func=_cmd_bench_pretrain, trains=True)


def _task_names() -> list[str]:
    from sim_bridge.tasks import TASKS

    return list(TASKS)


def _point(text: str) -> tuple[float, float, float]:
    """argparse type: x,y,z in metres."""
    try:
        point = tuple(float(v) for v in text.split(","))
    except ValueError:
        point = ()
    if len(point) != 3 or not all(map(math.isfinite, point)):
        raise argparse.ArgumentTypeError(f"expected x,y,z in metres, got {text!r}")
    return point


def _camera_list(text: str) -> tuple[str, ...]:
    from .features import CAMERA_NAMES

    names = () if text.strip().lower() == "none" else tuple(n.strip() for n in text.split(",") if n.strip())
    unknown = [n for n in names if n not in CAMERA_NAMES]
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown cameras {unknown}; valid: {', '.join(CAMERA_NAMES)} or 'none'")
    return names


def _task(name: str) -> str:
    """argparse type: a task name, or an error listing the valid ones."""
    from sim_bridge.tasks import TASKS

    if name not in TASKS:
        raise argparse.ArgumentTypeError(f"unknown task {name!r}; valid tasks: {', '.join(TASKS)}")
    return name


# --- recording and the ROS graph (vital.collect, vital.bags, vital.bringup) --------------------

def _cmd_collect(args: argparse.Namespace) -> int:
    from .collect import collect

    results = collect(args.task, args.episodes, Path(args.out), first_seed=args.seed, pad=args.pad,
                      height=args.height, width=args.width, cameras=args.cameras, dart_noise=args.dart_noise,
                      workers=args.workers)
    print(f"{args.task}: {sum(r['success'] for r in results)}/{len(results)} successful episodes under "
          f"{Path(args.out) / args.task}")
    return 0


def _cmd_bags(args: argparse.Namespace) -> int:
    from . import bags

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
    print(f"{len(found['finished'])} finished, {len(found['unfinished'])} unfinished episode bags under {args.root}")
    return 0


def _cmd_bringup(args: argparse.Namespace) -> int:
    from .bringup import BringupConfig, bringup

    return bringup(BringupConfig(task=args.task, operator=args.operator, record=args.record, out=args.out,
                                 seed=args.seed, pad=args.pad, height=args.height, width=args.width,
                                 camera_processes=args.camera_processes, episodes=args.episodes))


def _cmd_bench_graph(args: argparse.Namespace) -> int:
    from .bench_graph import bench_graph

    _print_json(bench_graph(args.task, seconds=args.seconds, collect_episodes=args.collect_episodes,
                            height=args.height, width=args.width))
    return 0


def _add_recording_commands(sub, bench_sub) -> None:
    collect = sub.add_parser("collect", help="scripted episodes straight to bags, without ROS")
    collect.add_argument("--task", type=_task, required=True)
    collect.add_argument("--episodes", type=int, required=True)
    collect.add_argument("--out", default="bags", help="bag root; episodes go to OUT/<task>/episode_NNNN (default: bags)")
    collect.add_argument("--seed", type=int, default=0, help="seed of the first episode; then +1 each (default: 0)")
    collect.add_argument("--pad", choices=("train", "test"), default="train", help="gel pad (default: train)")
    collect.add_argument("--height", type=int, default=240)
    collect.add_argument("--width", type=int, default=320)
    collect.add_argument("--cameras", type=_camera_list, default=None,
                         help="comma-separated cameras to record, or 'none' for physics-only bags "
                              "(for the state modality; default: all six)")
    collect.add_argument("--dart-noise", type=float, default=0.0, metavar="M",
                         help="DART corrective noise: std (m) on the executed goals, the operator's goal "
                              "recorded as the label (default: 0, off)")
    collect.add_argument("--workers", type=int, default=1,
                         help="processes sharing the seeds; the episodes land in seed order (default: 1)")
    collect.set_defaults(func=_cmd_collect)
    bags = sub.add_parser("bags", help="list finished and unfinished episode bags; recover cut ones")
    bags.add_argument("root", nargs="?", default="bags")
    bags.add_argument("--recover", action="store_true", help="rewrite the complete chunks of cut episodes")
    bags.set_defaults(func=_cmd_bags)
    up = sub.add_parser("bringup", help="start the ROS 2 node graph as processes; Ctrl-C stops it")
    up.add_argument("--task", type=_task, required=True)
    up.add_argument("--operator", choices=("scripted", "keyboard", "vr", "none"), default="scripted")
    up.add_argument("--record", action="store_true", help="also start the recorder (bags under --out)")
    up.add_argument("--out", default="bags")
    up.add_argument("--seed", type=int, default=0)
    up.add_argument("--pad", choices=("train", "test"), default="train")
    up.add_argument("--height", type=int, default=240)
    up.add_argument("--width", type=int, default=320)
    up.add_argument("--camera-processes", type=int, default=2)
    up.add_argument("--episodes", type=int, default=0, help="with --record: stop after this many (0: never)")
    up.set_defaults(func=_cmd_bringup)
    graph = bench_sub.add_parser("graph", help="the real-time ROS graph's rates and latencies, bag size, collect "
                                               "throughput (one JSON object)")
    graph.add_argument("--task", type=_task, default="usb_plug")
    graph.add_argument("--seconds", type=float, default=30.0, help="recording time measured (default: 30)")
    graph.add_argument("--collect-episodes", type=int, default=3, help="vital collect episodes timed (default: 3)")
    graph.add_argument("--height", type=int, default=240)
    graph.add_argument("--width", type=int, default=320)
    graph.set_defaults(func=_cmd_bench_graph)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="vital", description="VITaL Lab: visuo-tactile imitation learning.")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="scripted operator through each task (contact sheets, videos), then the "
                          "pipeline end to end on a few demos: pretrain, train, evaluate, print the table")
    demo.add_argument("--out", default="runs/demo", help="output folder (default: runs/demo)")
    demo.add_argument("--task", type=_task, action="append", help="task (repeatable; default: all)")
    demo.add_argument("--seed", type=int, default=0, help="episode seed (default: 0)")
    demo.add_argument("--scripted-only", action="store_true", help="only the scripted episodes, no learning")
    demo.add_argument("--recipe", choices=("state", "vital"), default="state",
                      help="end-to-end run: state (privileged sim state, cube_stack, about 10 min) or vital "
                           "(pretraining, visuo-tactile ACT, usb_plug, about 21 min); printed when it starts")
    demo.add_argument("--episodes", type=int, default=None, help="demos collected for the end-to-end run "
                      "(default: the recipe's, 40)")
    demo.add_argument("--trials", type=int, default=None, help="evaluation trials of the end-to-end run "
                      "(default: the recipe's, 10)")
    demo.set_defaults(func=_cmd_demo, trains=True)

    figure = sub.add_parser("figure", help="figures from the simulated lab")
    figure_sub = figure.add_subparsers(dest="figure", required=True)
    gel_figure = figure_sub.add_parser("gelsight", help="LAB previews of typical contacts and of both gel pads")
    gel_figure.add_argument("--out", default="docs/gelsight.png")
    gel_figure.add_argument("--seed", type=int, default=3)
    gel_figure.set_defaults(func=_cmd_figure_gelsight)

    bench = sub.add_parser("bench", help="benchmarks that print figures")
    bench_sub = bench.add_subparsers(dest="bench", required=True)
    sim = bench_sub.add_parser("sim", help="real-time factor of physics alone and with six cameras")
    sim.add_argument("--task", type=_task, default="usb_plug")
    sim.add_argument("--height", type=int, default=240)
    sim.add_argument("--width", type=int, default=320)
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument("--json", action="store_true", help="print one JSON object")
    sim.set_defaults(func=_cmd_bench_sim)
    ops = bench_sub.add_parser("operators", help="scripted operators' success rate and episode length")
    ops.add_argument("--task", type=_task, action="append", help="task (repeatable; default: all)")
    ops.add_argument("--episodes", type=int, default=50)
    ops.add_argument("--first-seed", type=int, default=0)
    ops.add_argument("--noise", type=float, default=0.0, help="std (m) of Gaussian goal noise (paper: 0.0025)")
    ops.add_argument("--blind", action="store_true", help="usb_plug operator without feedback after the grasp")
    ops.add_argument("--json", action="store_true", help="print one JSON object")
    ops.set_defaults(func=_cmd_bench_operators)
    gel = bench_sub.add_parser("gelsight", help="milliseconds per simulated GelSight frame")
    gel.add_argument("--task", type=_task, default="usb_plug")
    gel.add_argument("--pad", choices=["train", "test"], default="train")
    gel.add_argument("--all-cores", action="store_true", help="do not pin the process to one core")
    gel.add_argument("--json", action="store_true", help="print one JSON object")
    gel.set_defaults(func=_cmd_bench_gelsight)
    box = bench_sub.add_parser("workspace", help="how steadily the arm holds a goal at each corner of the "
                               "workspace box; with --bags, the box the demos' goals span")
    box.add_argument("--low", type=_point, help="x,y,z (m) of the box's low corner (default: the lab's)")
    box.add_argument("--high", type=_point, help="x,y,z (m) of the box's high corner (default: the lab's)")
    box.add_argument("--task", type=_task, default="cube_stack", help="scene and home pose to start from")
    box.add_argument("--bags", help="episode bags whose goals to span (e.g. bags/cube_stack)")
    box.add_argument("--json", action="store_true", help="print one JSON object")
    box.set_defaults(func=_cmd_bench_workspace)
    _add_recording_commands(sub, bench_sub)
    _add_learning_commands(sub, bench_sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "trains", False):
        train_alone()
    try:
        return args.func(args)
    except ValueError as error:
        print(f"vital: error: {error}", file=sys.stderr)
        return 2
