"""The ``fewt`` command line: thin wrappers over library functions.

Subcommands:
    blocks  Parameters, FLOPs and CPU latency of each freqattn block inside a timm ResNet18.
    train   Train a preset on a directory of ACT-layout HDF5 episodes.
    record  Record scripted demonstrations of a sim task to ACT-layout HDF5.
    video   Write an mp4 or gif of a recorded episode.
    eval    Roll out a checkpoint in a sim task and report per-stage success rates.
    flops   Table I: parameters and FLOPs per preset, with deltas against act.
    gradcam Grad-CAM panel of one or two checkpoints on a recorded frame (Fig. 3).
    plots   Alpha over training (Fig. 6), training curves, success-rate distributions (Fig. 8).
    quickstart  Record, train ACT and FEWT, evaluate both and write a report (``make demo``).
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

__all__ = ["main", "parse_size", "UsageError"]


class UsageError(ValueError):
    """A command-line value that cannot work (exit code 2); raised before anything starts."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors, ``fewt <command>: error: ...`` (exit 2), like the rest of the CLI."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _checked(build):
    """Build a config, turning its validation error into a :class:`UsageError`."""
    try:
        return build()
    except ValueError as err:
        raise UsageError(str(err)) from err


def parse_size(text: str) -> tuple[int, int]:
    """Parse ``"HxW"`` (e.g. ``"480x640"``) into ``(H, W)``."""
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected HxW such as 480x640; got {text!r}") from err
    if h <= 0 or w <= 0:
        raise argparse.ArgumentTypeError(f"image size must be positive; got {text!r}")
    return h, w


def init_logging(verbose: bool = False) -> None:
    """Configure logging once, for the command line."""
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO, format="%(levelname)s %(name)s: %(message)s")


def _cmd_blocks(args: argparse.Namespace) -> int:
    import torch

    from freqattn.analysis.report import block_report, format_table

    if args.threads:
        torch.set_num_threads(args.threads)
    rows = block_report(args.image_size, batch_size=args.batch_size, repeats=args.repeats)
    print(format_table(rows, args.image_size, args.batch_size))
    return 0


def parse_override(text: str) -> tuple[str, object]:
    """Parse ``key=value`` with a JSON value (``chunk_size=50``, ``cameras=["top"]``, ``ts_dwt=true``)."""
    import json

    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected key=value; got {text!r}")
    try:
        parsed = json.loads(value)
    except json.JSONDecodeError:
        parsed = value  # a bare string
    if isinstance(parsed, list):
        parsed = tuple(parsed)
    return key, parsed


def _cmd_train(args: argparse.Namespace) -> int:
    from .train import TrainConfig, train

    cfg = _checked(lambda: TrainConfig(
        data=args.data, preset=args.preset, scale=args.scale, steps=args.steps, out=args.out, seed=args.seed,
        batch_size=args.batch_size, val_every=args.val_every, save_every=args.save_every, keep_every=args.keep_every,
        log_every=args.log_every, num_workers=args.workers, bf16=args.bf16, channels_last=args.channels_last,
        compile=args.compile, device=args.device, resume=args.resume,
        overrides=dict(args.set or []),
    ))
    _checked(cfg.policy_config)  # an unknown or invalid --set fails here, before anything starts
    summary = train(cfg)
    logging.getLogger("fewt").info("done: %s", summary)
    return 0


def _cmd_record(args: argparse.Namespace) -> int:
    from sim_tasks.recording import RecordConfig, record, write_video

    cfg = _checked(lambda: RecordConfig(
        task=args.task, episodes=args.episodes, out=args.out, cameras=tuple(args.cameras), image_size=args.size,
        workers=args.workers, compression=None if args.compression == "none" else args.compression, seed=args.seed))
    summary = record(cfg)
    print(summary.format())
    if args.video:
        path = write_video(f"{args.out}/episode_0.hdf5", f"{args.out}/episode_0.mp4")
        print(f"video: {path}")
    return 0


def _cmd_video(args: argparse.Namespace) -> int:
    from sim_tasks.recording import write_video

    print(write_video(args.episode, args.out, camera=args.camera, stride=args.stride))
    return 0


def _cmd_eval(args: argparse.Namespace) -> int:
    from .evaluate import EvalConfig, evaluate, format_result

    cfg = _checked(lambda: EvalConfig(ckpt=args.ckpt, task=args.task, episodes=args.episodes, seed=args.seed,
                                      workers=args.workers, video_dir=args.video, out=args.out,
                                      temporal_ensemble_coeff=args.temporal_ensemble,
                                      n_action_steps=args.chunk_queue))
    result = evaluate(cfg)
    print(format_result(result))
    print(f"result: {result['path']}")
    return 0


def _cmd_flops(args: argparse.Namespace) -> int:
    from .analysis.flops_table import format_cost_table, policy_costs, write_cost_tables

    rows = policy_costs(args.presets, args.image_size, args.scale)
    print(format_cost_table(rows, args.image_size))
    if args.out:
        paths = write_cost_tables(rows, args.image_size, args.out)
        print("written:", ", ".join(paths.values()))
    return 0


def _cmd_gradcam(args: argparse.Namespace) -> int:
    from .analysis.gradcam import gradcam_panel
    from .dataset import EpisodeDataset
    from .train import load_policy

    policies = [load_policy(c) for c in args.ckpt]
    cfg = policies[0].config
    if args.camera not in cfg.cameras:
        raise UsageError(f"--camera {args.camera!r} is not one of the policy's cameras {cfg.cameras}")
    sample = EpisodeDataset([args.episode], cfg)[(0, args.frame)]
    obs = {"qpos": sample["qpos"][None], "images": sample["images"][None]}
    if cfg.use_imu:
        obs["imu"] = sample["imu"][None]
    names = args.names or [c.split("/")[-2] if "/" in c else c for c in args.ckpt]
    target = int(args.target) if args.target.isdigit() else args.target
    out = gradcam_panel(list(zip(names, policies)), obs, args.out, cfg.cameras.index(args.camera), target,
                        method=args.method)
    print(out)
    return 0


def _cmd_plots(args: argparse.Namespace) -> int:
    from .analysis.plots import alpha_history, plot_alpha, plot_success_distributions, plot_training_curves

    runs = dict(r.split("=", 1) if "=" in r else (r.rstrip("/").split("/")[-1], r) for r in args.runs or [])
    if runs:
        print(plot_training_curves(runs, f"{args.out}/training_curves.png"))
        alphas = {k: h for k, v in runs.items() if (h := alpha_history(v))}
        if alphas:
            print(plot_alpha(alphas, f"{args.out}/alpha.png"))
    if args.evals:
        groups: dict[str, list[str]] = {}
        for item in args.evals:
            label, _, path = item.partition("=")
            groups.setdefault(label, []).append(path)
        print(plot_success_distributions(groups, f"{args.out}/success_rates.png"))
    return 0


def _cmd_quickstart(args: argparse.Namespace) -> int:
    from .quickstart import QuickstartConfig, quickstart

    cfg = _checked(lambda: QuickstartConfig(task=args.task, budget_minutes=args.budget_minutes, out=args.out,
                                            seed=args.seed, workers=args.workers, presets=args.presets))
    res = quickstart(cfg)
    print(f"report: {res['report']['markdown']} and {res['report']['html']}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``fewt``."""
    parser = _Parser(prog="fewt", description="FEWT / freqattn command line")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("blocks", help="params, FLOPs and CPU latency of each block inside a timm ResNet18")
    p.add_argument("--image-size", type=parse_size, default=(120, 160), help="HxW (default 120x160)")
    p.add_argument("--batch-size", type=int, default=1)
    p.add_argument("--repeats", type=int, default=5, help="timed repetitions per measurement")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch default)")
    p.set_defaults(func=_cmd_blocks)

    from .presets import PRESETS, SCALES

    p = sub.add_parser("train", help="train a preset on ACT-layout HDF5 episodes")
    p.add_argument("--preset", default="fewt", choices=sorted(PRESETS))
    p.add_argument("--scale", default="full", choices=sorted(SCALES),
                   help="; ".join(f"{k}: {v.description}" for k, v in SCALES.items()))
    p.add_argument("--data", required=True, help="directory of episode_*.hdf5")
    p.add_argument("--steps", type=int, default=None, help="gradient steps (default: the scale's recipe)")
    p.add_argument("--out", default="runs/train")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--batch-size", type=int, default=None)
    p.add_argument("--val-every", type=int, default=500)
    p.add_argument("--save-every", type=int, default=500)
    p.add_argument("--keep-every", type=int, default=None, help="also keep OUT/step_<n>.safetensors every N steps")
    p.add_argument("--log-every", type=int, default=10)
    p.add_argument("--workers", type=int, default=0, help="DataLoader workers")
    p.add_argument("--bf16", action=argparse.BooleanOptionalAction, default=None,
                   help="bfloat16 autocast (default: the scale's recipe)")
    p.add_argument("--channels-last", action=argparse.BooleanOptionalAction, default=None,
                   help="NHWC backbone (default: the scale's recipe)")
    p.add_argument("--compile", action="store_true", help="torch.compile the network")
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.safetensors (or a legacy last.pt)")
    p.add_argument("--set", type=parse_override, action="append", metavar="KEY=VALUE",
                   help="override a policy config field (JSON value), repeatable")
    p.set_defaults(func=_cmd_train)

    p = sub.add_parser("record", help="record scripted demonstrations of a sim task")
    p.add_argument("--task", required=True)
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--out", required=True)
    p.add_argument("--cameras", nargs="+", default=["top"])
    p.add_argument("--size", type=parse_size, default=(480, 640), help="HxW (default 480x640)")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--compression", choices=["gzip", "lzf", "none"], default="none")
    p.add_argument("--seed", type=int, default=0, help="first seed to try")
    p.add_argument("--video", action="store_true", help="also write OUT/episode_0.mp4")
    p.set_defaults(func=_cmd_record)

    p = sub.add_parser("video", help="write an mp4 or gif of a recorded episode")
    p.add_argument("episode", help="path of an episode_*.hdf5")
    p.add_argument("out", help="output .mp4 or .gif")
    p.add_argument("--camera", default=None)
    p.add_argument("--stride", type=int, default=1, help="keep every n-th frame")
    p.set_defaults(func=_cmd_video)

    p = sub.add_parser("eval", help="roll out a checkpoint in a sim task")
    p.add_argument("--ckpt", required=True)
    p.add_argument("--task", required=True)
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--video", default=None, metavar="DIR", help="write an mp4 of the first rollout here")
    p.add_argument("--out", default=None, help="JSON result path")
    p.add_argument("--temporal-ensemble", type=float, default=None, metavar="K",
                   help="temporal ensembling with weights exp(-K i) (ACT: 0.01)")
    p.add_argument("--chunk-queue", type=int, default=None, metavar="N",
                   help="chunk queue: execute N actions of each predicted chunk (ACT without ensembling: 100)")
    p.set_defaults(func=_cmd_eval)

    p = sub.add_parser("flops", help="parameters and FLOPs per preset (Table I)")
    p.add_argument("--presets", nargs="+", default=["act", "ema_act", "fe_ema_act", "ts_dwt_act", "fewt"])
    p.add_argument("--image-size", type=parse_size, default=(480, 640))
    p.add_argument("--scale", default="full", choices=sorted(SCALES))
    p.add_argument("--out", default=None, help="directory for flops.md / flops.csv / flops_by_module.csv")
    p.set_defaults(func=_cmd_flops)

    p = sub.add_parser("gradcam", help="Grad-CAM panel of checkpoints on a recorded frame (Fig. 3)")
    p.add_argument("--ckpt", nargs="+", required=True, help="one or two checkpoints (e.g. ACT and FEWT)")
    p.add_argument("--names", nargs="+", default=None)
    p.add_argument("--episode", required=True, help="an episode_*.hdf5")
    p.add_argument("--frame", type=int, default=0)
    p.add_argument("--camera", default="top")
    p.add_argument("--target", default="first_action", help="'first_action' or a joint index")
    p.add_argument("--method", default="gradcam", choices=["gradcam", "layercam", "hirescam"])
    p.add_argument("--out", default="gradcam.png")
    p.set_defaults(func=_cmd_gradcam)

    p = sub.add_parser("plots", help="training curves, alpha (Fig. 6) and success-rate distributions (Fig. 8)")
    p.add_argument("--runs", nargs="*", help="run directories, optionally LABEL=DIR")
    p.add_argument("--evals", nargs="*", help="LABEL=eval.json, repeatable per label")
    p.add_argument("--out", default=".")
    p.set_defaults(func=_cmd_plots)

    p = sub.add_parser("quickstart", help="FEWT end to end on a CPU: record, train, evaluate, report")
    p.add_argument("--task", default="transfer_cube")
    p.add_argument("--budget-minutes", type=float, default=30.0)
    p.add_argument("--out", default="runs/quickstart")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--presets", nargs="+", default=None, help="policies to train (default: what the budget fits)")
    p.set_defaults(func=_cmd_quickstart)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``fewt`` console script.

    An expected error prints one line, ``fewt <command>: error: <message>``, and exits with 2 for a
    usage error (a value that cannot work, found before anything starts) or 1 for a runtime error
    (missing or damaged data or checkpoint, a failed run). ``-v`` adds the traceback.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    init_logging(args.verbose)
    try:
        return args.func(args)
    except (ValueError, OSError, KeyError, RuntimeError) as err:
        if args.verbose:
            logging.getLogger("fewt").exception("traceback")
        message = str(err.args[0]) if isinstance(err, KeyError) and err.args else str(err)
        print(f"fewt {args.command}: error: {message}", file=sys.stderr)
        return 2 if isinstance(err, UsageError) else 1


if __name__ == "__main__":
    sys.exit(main())
