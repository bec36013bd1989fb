"""The learning commands: `vital pretrain`, `tsne`, `train`, `eval`, `curve`, `reproduce`, and the
learning benchmarks (`vital bench pretrain|train|policy`)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..eval.grid_recipes import DEFAULT_GRID_RECIPE, GRID_RECIPES, grid_recipe
from ..eval.protocol import KEEP_RULES
from .common import add_device, first_process, print_json, task_name


def _cmd_pretrain(args: argparse.Namespace) -> int:
    from ..models.pretraining.configuration_pretraining import make_config
    from ..training.pretrain import pretrain

    overrides = list(args.set or [])
    if args.steps is not None:
        overrides.append(f"steps={args.steps}")
    if args.init_weights:
        overrides.append(f"init_weights={args.init_weights}")
    metrics = pretrain(Path(args.bags), make_config(args.profile, overrides), Path(args.out),
                       cache_dir=Path(args.cache) if args.cache else None, device=args.device,
                       loader_workers=args.loader_workers)
    if first_process():
        print(f"retrieval top-1 (tactile -> camera among {1 / metrics['chance']:.0f}): "
              f"{metrics['retrieval_top1_before']:.3f} before, {metrics['retrieval_top1_after']:.3f} after; "
              f"encoders in {args.out}")
    return 0


def _cmd_tsne(args: argparse.Namespace) -> int:
    from ..eval.tsne import tsne_figure

    print(tsne_figure(Path(args.bags), Path(args.encoders), Path(args.out), camera=args.camera,
                      episode=args.episode, cache_dir=Path(args.cache) if args.cache else None))
    return 0


def _cmd_bench_pretrain(args: argparse.Namespace) -> int:
    from ..bench.training import bench_pretrain

    print_json(bench_pretrain(Path(args.bags), args.profile, steps=args.steps, overrides=args.set,
                               cache_dir=Path(args.cache) if args.cache else None, device=args.device))
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    from ..training.train import make_config, recorded_task, train

    overrides = list(args.set or [])
    if args.steps is not None:
        overrides.append(f"steps={args.steps}")
    config = make_config(args.policy, args.profile, args.modality, args.encoders, overrides)
    rollouts = None
    if args.eval_every:
        from ..eval.curves import RolloutCheck

        task = args.eval_task or recorded_task(Path(args.bags))
        rollouts = RolloutCheck(task=task, every=args.eval_every, trials=args.eval_trials, noise=args.eval_noise,
                                pad=args.eval_pad, workers=args.eval_workers, keep=args.keep)
    metrics = train(args.policy, Path(args.bags), config, Path(args.out), cache_dir=Path(args.cache) if args.cache else None,
                    device=args.device, rollouts=rollouts, loader_workers=args.loader_workers,
                    tensorboard=not args.no_tensorboard, keep_snapshots=args.keep_snapshots)
    if first_process():
        if rollouts is not None:
            print(f"{args.policy} ({args.modality}): kept ({args.keep}) step {metrics.get('best_step')}, rollout "
                  f"success {metrics.get('best_success_rate', 0.0):.2f}; checkpoint {args.out}, curve {metrics.get('curve')}")
        else:
            print(f"{args.policy} ({args.modality}): best validation loss {metrics.get('best_val_loss', float('nan')):.4f} "
                  f"at step {metrics.get('best_step')}; checkpoint {args.out}")
    return 0


def _cmd_bench_train(args: argparse.Namespace) -> int:
    from ..bench.training import bench_train

    result = bench_train(Path(args.bags), args.policy, args.profile, args.modality, steps=args.steps,
                         encoders=None if args.encoders == "none" else args.encoders, overrides=args.set,
                         cache_dir=Path(args.cache) if args.cache else None, device=args.device)
    if args.json:
        print_json(result)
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
    from ..bench.policy import bench_policy

    result = bench_policy(Path(args.policy), steps=args.steps, threads=args.threads, plan_ahead=args.plan_ahead,
                          device=args.device)
    if args.json:
        print_json(result)
    else:
        print(f"{result['policy']} ({result['modality']}) on {result['device']}: p50 {result['p50_ms']:.1f} ms, "
              f"p95 {result['p95_ms']:.1f} ms per step")
    return 0


def _cmd_eval(args: argparse.Namespace) -> int:
    from ..eval.evaluate import evaluate

    try:
        video_seeds = [int(seed) for seed in args.video_seeds.split(",")] if args.video_seeds else None
    except ValueError:
        raise ValueError(f"--video-seeds takes trial seeds separated by commas (1000,1003), got {args.video_seeds!r}") from None
    result = evaluate(Path(args.policy), args.task, trials=args.trials, noise=args.noise, pad=args.pad,
                      first_seed=args.first_seed, workers=args.workers,
                      video_dir=Path(args.video) if args.video else None, video_seeds=video_seeds,
                      plan_ahead=args.plan_ahead, device=args.device, overrides=tuple(args.set))
    if args.json:
        print_json(result)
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

    from ..eval.reproduce import cells, default_runs, reproduce, write_report

    split = lambda text: [x for x in text.split(",") if x]  # noqa: E731
    grid = cells(split(args.policies), split(args.modalities), split(args.encoders))
    recipe = grid_recipe(args.recipe)
    command = "vital " + " ".join(shlex.quote(a) for a in sys.argv[1:] if a != "--report-only")
    if args.report_only:
        runs = Path(args.runs) if args.runs else default_runs(args.task, args.profile, args.recipe)
        print(f"report: {write_report(args.task, args.profile, Path(args.docs), command, runs, args.recipe)}")
        return 0
    print(f"recipe {recipe.describe(args.task)}")
    results = reproduce(args.task, args.profile, bags=Path(args.bags), runs=Path(args.runs) if args.runs else None,
                        docs=Path(args.docs), episodes=args.episodes, trials=args.trials, noise=args.noise,
                        pad=args.pad, max_steps=args.max_steps, workers=args.workers, grid=grid,
                        pretrain_overrides=args.pretrain_set, train_overrides=args.train_set,
                        cache_dir=Path(args.cache) if args.cache else None, video=not args.no_video,
                        command=command, device=args.device, eval_every=args.eval_every, eval_trials=args.eval_trials,
                        recipe=args.recipe)
    for name, result in results.items():
        low, high = result["wilson_95"]
        print(f"{name:28s} success {result['success_rate']:.2f} [{low:.2f}, {high:.2f}], "
              f"strain median {result['strain_median']:.3f} px")
    print(f"report: {Path(args.docs) / f'{recipe.files(args.task, args.profile)}.md'}")
    return 0


def _evaluation_record(spec: str) -> dict:
    """An evaluation record: a `vital eval --json` file, or GRID.json:CELL (a cell of a `vital reproduce` record)."""
    from ..eval.reproduce import load_store

    path, colon, cell = spec.rpartition(":") if spec.rpartition(":")[0].endswith(".json") else (spec, "", "")
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such evaluation record")
    if cell:
        cells = load_store(path)["cells"]
        if cell not in cells:
            raise ValueError(f"{path} has no cell {cell!r} (cells: {', '.join(cells)})")
        return cells[cell]
    try:
        record = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"{path}: not an evaluation record ({error})") from None
    if not isinstance(record, dict) or not {"trials", "success_rate"} <= set(record):
        raise ValueError(f"{path}: not an evaluation record (`vital eval --json`); for a grid cell give {path}:CELL")
    return record


def _cmd_compare(args: argparse.Namespace) -> int:
    from ..eval.claims import compare

    result = compare(_evaluation_record(args.first), _evaluation_record(args.second))
    if args.json:
        print_json(result)
        return 0
    a, n, b, m, p = result["success"]
    print(f"success: {a}/{n} -> {b}/{m} (Fisher's exact test, two-sided: p {p:.2g})")
    for stage, (x, y, p) in result["stages"].items():
        print(f"{stage}: {x}/{n} -> {y}/{m} (p {p:.2g})")
    if result["strain"] is not None:
        before, after, p = result["strain"]
        print(f"strain median: {before:.3f} -> {after:.3f} px (Mann-Whitney U, two-sided: p {p:.2g})")
    return 0


def add_commands(sub, bench_sub) -> None:
    """pretrain, tsne, train, eval, curve, reproduce, and the learning benchmarks (bench pretrain, train, policy)."""
    pre = sub.add_parser("pretrain", help="VITaL visuo-tactile contrastive pretraining of the encoders")
    pre.add_argument("--bags", required=True, help="folder of episode bags (searched recursively)")
    pre.add_argument("--profile", choices=["cpu", "paper"], default="cpu")
    pre.add_argument("--out", required=True, help="encoders checkpoint to write (metrics.json goes beside it)")
    pre.add_argument("--steps", type=int, help="optimisation steps (overrides the profile)")
    pre.add_argument("--init-weights", help="torchvision resnet18 state dict to initialise both encoders")
    pre.add_argument("--set", action="append", metavar="KEY=VALUE", help="override any profile value (repeatable)")
    pre.add_argument("--cache", help="episode cache folder (default: $VITAL_CACHE or ~/.cache/vital)")
    add_device(pre, loader=True)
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
    add_device(tr, loader=True)
    tr.add_argument("--eval-every", type=int, metavar="N",
                    help="roll the policy out in the lab every N steps (and at the end); keep the checkpoint "
                    "--keep chooses; curve in OUT.curve.csv / .png")
    tr.add_argument("--keep", choices=KEEP_RULES, default="best",
                    help="with --eval-every, the checkpoint kept as OUT: best (the highest rollout success, the later "
                    "step on a tie; default) or last (the last step's weights, the checks only drawing the curve)")
    tr.add_argument("--eval-trials", type=int, default=20, metavar="K", help="trials per rollout check (default: 20)")
    tr.add_argument("--eval-task", type=task_name, help="task to roll out in (default: the one the bags record)")
    tr.add_argument("--eval-noise", type=float, default=0.0025, help="goal noise std (m) of the checks (paper: 0.0025)")
    tr.add_argument("--eval-pad", choices=["train", "test"], default="test")
    tr.add_argument("--eval-workers", type=int, default=2, help="rollout worker processes")
    tr.add_argument("--keep-snapshots", action="store_true",
                    help="keep every rolled-out checkpoint (OUT stem.stepNNNNNNN.pt), not only the best")
    tr.add_argument("--no-tensorboard", action="store_true", help="do not write TensorBoard event files (OUT.tb/)")
    tr.set_defaults(func=_cmd_train, trains=True)

    ev = sub.add_parser("eval", help="success rate of a trained policy in the lab (the paper's protocol)")
    ev.add_argument("--policy", required=True)
    ev.add_argument("--task", type=task_name, required=True)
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
    add_device(ev)
    ev.set_defaults(func=_cmd_eval)

    _add_curve_command(sub)
    cmp = sub.add_parser("compare", help="two evaluation records compared as the claims are: success and each "
                         "stage (Fisher's exact test), strain (Mann-Whitney U)")
    cmp.add_argument("first", help="a `vital eval --json` file, or GRID.json:CELL of a `vital reproduce` record")
    cmp.add_argument("second", help="the same, compared against the first")
    cmp.add_argument("--json", action="store_true", help="print one JSON object")
    cmp.set_defaults(func=_cmd_compare)

    rep = sub.add_parser("reproduce", help="the paper's grid for one task: demos, pretraining, ACT + DP x "
                         "modalities x encoders, evaluation, docs/results/<task>_<profile>.md (resumable)")
    rep.add_argument("--task", type=task_name, required=True)
    rep.add_argument("--profile", choices=["cpu", "paper"], default="cpu")
    rep.add_argument("--recipe", choices=list(GRID_RECIPES), default=DEFAULT_GRID_RECIPE,
                     help="what demos, pretraining and cells get beyond the profile (vital/eval/grid_recipes.py; "
                     "frozen: issue 22's, files <task>_<profile>_frozen.*; default: %(default)s, the profile alone)")
    rep.add_argument("--bags", default="bags", help="demos are reused from / collected into BAGS/<task>")
    rep.add_argument("--episodes", type=int, default=100, help="demonstrations to have (paper: 100)")
    rep.add_argument("--runs", help="demos' encoders, checkpoints and videos (default runs/reproduce/<task>_<profile>"
                     "[_<recipe>]); the cells' records go to DOCS/<task>_<profile>[_<recipe>].json")
    rep.add_argument("--docs", default="docs/results", help="where the report, its JSON and its chart go")
    rep.add_argument("--policies", default="act,diffusion")
    rep.add_argument("--modalities", default="vision,visuotactile,tactile")
    rep.add_argument("--encoders", default="random,vital")
    rep.add_argument("--trials", type=int, default=20)
    rep.add_argument("--noise", type=float, default=0.0025)
    rep.add_argument("--pad", choices=["train", "test"], default="test")
    rep.add_argument("--max-steps", type=int, default=300)
    rep.add_argument("--workers", type=int, default=2, help="collection and evaluation worker processes (default: 2)")
    rep.add_argument("--pretrain-set", action="append", metavar="KEY=VALUE", help="override a pretraining value")
    rep.add_argument("--train-set", action="append", metavar="KEY=VALUE",
                     help="override a policy value in every cell; act:KEY=VALUE or diffusion:KEY=VALUE for one policy")
    rep.add_argument("--no-video", action="store_true", help="do not film the first trial of each cell")
    rep.add_argument("--report-only", action="store_true", help="rewrite the report from the finished cells; run nothing")
    rep.add_argument("--cache")
    rep.add_argument("--eval-every", type=int, metavar="N",
                     help="rollout checks every N training steps, the kept checkpoint being the most successful "
                     "(default: the recipe's checks spread over the steps, 4 for profile, 2 for frozen; "
                     "0: none, keep the lowest validation loss)")
    rep.add_argument("--eval-trials", type=int, default=10, metavar="K", help="trials per rollout check (default: 10)")
    add_device(rep)
    rep.set_defaults(func=_cmd_reproduce, trains=True)

    pol = bench_sub.add_parser("policy", help="inference latency per control step of a trained policy")
    pol.add_argument("--policy", required=True, help="policy checkpoint")
    pol.add_argument("--steps", type=int, default=60)
    pol.add_argument("--threads", type=int, default=1, help="torch threads (policy_node's default: 1)")
    pol.add_argument("--plan-ahead", type=int, default=0,
                     help="plan queued chunks this many ticks ahead on a worker thread, as policy_node does")
    pol.add_argument("--json", action="store_true")
    add_device(pol)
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
    add_device(btr)
    btr.set_defaults(func=_cmd_bench_train, trains=True)

    bench = bench_sub.add_parser("pretrain", help="pretraining images/s, peak memory, dataloader samples/s")
    bench.add_argument("--bags", required=True)
    bench.add_argument("--profile", choices=["cpu", "paper"], default="cpu")
    bench.add_argument("--steps", type=int, default=10)
    bench.add_argument("--set", action="append", metavar="KEY=VALUE")
    bench.add_argument("--cache")
    bench.add_argument("--json", action="store_true", help="accepted for symmetry: the output is always one JSON object")
    add_device(bench)
    bench.set_defaults(func=_cmd_bench_pretrain, trains=True)


def _add_curve_command(subparsers) -> None:
    from ..eval.protocol import CURVE_SEED, PADS
    from ..training.run_files import snapshot_path

    """``vital curve``: the rollout learning curve over a run's saved checkpoints (resumable)."""
    p = subparsers.add_parser("curve", help="rollout success over a run's saved checkpoints: <out>.curve.csv "
                              "and .png (the paper's protocol; resumable)")
    p.add_argument("checkpoints", nargs="*", help="policy checkpoint files (each evaluated at its metrics' last_step)")
    p.add_argument("--run", help=f"a `vital train --out` path: evaluate its step snapshots "
                                 f"({snapshot_path(Path('OUT.pt'), 100).name}); the CSV defaults to OUT.curve.csv")
    p.add_argument("--task", type=task_name, required=True)
    p.add_argument("--out", help="curve CSV to write or resume (the PNG goes beside it)")
    p.add_argument("--trials", type=int, default=20)
    p.add_argument("--noise", type=float, default=0.0025, help="std (m) of the goal noise (paper: 0.0025)")
    p.add_argument("--pad", choices=PADS, default="test")
    p.add_argument("--first-seed", type=int, default=CURVE_SEED,
                   help=f"trial seeds start here (default {CURVE_SEED}: apart from the demos' and `vital eval`'s)")
    p.add_argument("--max-steps", type=int, default=300)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a deployment setting the checkpoints run with (repeatable), as `vital eval --set`")
    p.add_argument("--device", default="cpu", help="where the policy runs, if evaluation takes a device (default: cpu)")
    p.set_defaults(func=_cmd_curve)


def _cmd_curve(args: argparse.Namespace) -> int:
    from ..eval.curves import RolloutCheck, best_point, curve_from_checkpoints
    from ..training.run_files import curve_paths, run_snapshots

    checkpoints = [Path(c) for c in args.checkpoints]
    if args.run:
        snapshots = run_snapshots(Path(args.run))
        checkpoints += snapshots or [Path(args.run)]
    if not checkpoints:
        raise ValueError("no checkpoints: give checkpoint files or --run")
    out = Path(args.out) if args.out else curve_paths(Path(args.run or checkpoints[0]))[0]
    check = RolloutCheck(args.task, every=1, trials=args.trials, noise=args.noise, pad=args.pad,
                         first_seed=args.first_seed, max_steps=args.max_steps, workers=args.workers,
                         overrides=tuple(args.set))
    points = curve_from_checkpoints(check, checkpoints, out, device=args.device)
    best = best_point(points)
    print(f"curve: {out} and {out.with_suffix('.png')}, {len(points)} points; best step {best.step}: success "
          f"{best.successes}/{best.trials} [{best.wilson_low:.2f}, {best.wilson_high:.2f}] ({best.checkpoint})")
    return 0
