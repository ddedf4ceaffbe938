"""The ``fewt`` command line: thin wrappers over library functions.

Subcommands:
    blocks  Parameters, FLOPs and CPU latency of each freqattn block inside a timm ResNet18.
    train   Train a preset on a directory of ACT-layout HDF5 episodes.
    record  Record scripted demonstrations of a sim task to ACT-layout HDF5.
    video   Write an mp4 or gif of a recorded episode.
    eval    Roll out a checkpoint in a sim task and report per-stage success rates.
    flops   Table I: parameters and FLOPs per preset, with deltas against act.
    gradcam Grad-CAM panel of checkpoints side by side on a recorded frame (Fig. 3).
    plots   Alpha over training (Fig. 6), training curves, success-rate distributions (Fig. 8).
    quickstart  Record, train ACT and FEWT, evaluate both and write a report (``make demo``).
    export  Export a checkpoint's inference graph to ONNX and check it with onnxruntime.

Each command imports what it runs inside its own functions, on purpose: building the parser (``fewt
--help``, a usage error) then loads neither timm, MuJoCo, LeRobot, onnx nor the analysis extras, and
a command whose extra is not installed fails alone.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import re
import sys
from collections.abc import Sequence

__all__ = ["main", "parse_size", "UsageError"]


class UsageError(ValueError):
    """A command-line value that cannot work (exit code 2); raised before anything starts."""


def show_value(value: object) -> str:
    """A default as the user would type it: ``480x640`` for a size, ``top left_wrist`` for a list."""
    if isinstance(value, (tuple, list)):
        if len(value) == 2 and all(isinstance(v, int) and not isinstance(v, bool) for v in value):
            return f"{value[0]}x{value[1]}"
        return " ".join(str(v) for v in value)
    return str(value)


class _Help(argparse.HelpFormatter):
    """Shows an option's default in the user's syntax when it has one (not for required options, plain
    flags or None, whose help says what happens)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = (action.help or "").replace("%", "%%") if action.help is not argparse.SUPPRESS else action.help
        default = action.default
        if (action.required or default is None or default is argparse.SUPPRESS or "default" in text
                or (default is False and action.nargs == 0)):
            return text
        if isinstance(action, argparse.BooleanOptionalAction):
            shown = action.option_strings[0] if default else action.option_strings[1]
        elif isinstance(default, (tuple, list)) and not default:
            shown = "none"
        else:
            shown = show_value(default)
        return f"{text} (default: {shown.replace('%', '%%')})".strip()


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors, ``fewt <command>: error: ...`` (exit 2), like the rest of the CLI,
    and every default shown in ``--help``."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", _Help)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _checked(build):
    """Build a config, turning its validation error into a :class:`UsageError`."""
    try:
        return build()
    except ValueError as err:
        raise UsageError(str(err)) from err


def _options(p: argparse.ArgumentParser, config_cls: type, **specs: dict) -> None:
    """One option per field of the config dataclass ``config_cls``, its default taken from the dataclass.

    ``specs`` maps a field name to ``add_argument`` keywords (``flags`` renames the option, which is
    ``--field-name`` otherwise); the destination is the field's name, so :func:`_config` can build the
    config from the parsed namespace. A field without a default is a required option. The config
    dataclasses are thus the only owner of every default.
    """
    fields = {f.name: f for f in dataclasses.fields(config_cls)}
    docs = field_docs(config_cls)
    for name, spec in specs.items():
        f = fields[name]  # a KeyError here is a typo in this file
        spec = dict(spec)
        spec.setdefault("help", docs.get(name, ""))
        flags = spec.pop("flags", None) or ["--" + name.replace("_", "-")]
        if f.default is not dataclasses.MISSING:
            spec.setdefault("default", f.default)
        elif f.default_factory is not dataclasses.MISSING:
            spec.setdefault("default", f.default_factory())
        else:
            spec.setdefault("required", True)
        p.add_argument(*flags, dest=name, **spec)


def field_docs(config_cls: type) -> dict[str, str]:
    """The Google-style ``Args:`` entries of a dataclass docstring, continuation lines joined."""
    docs: dict[str, str] = {}
    for name, first, rest in re.findall(r"^ {8}(\w+): (.*)\n((?: {12,}.*\n)*)", (config_cls.__doc__ or "") + "\n",
                                        flags=re.M):
        docs[name] = " ".join([first.strip(), *(line.strip() for line in rest.splitlines())]).replace("``", "")
    return docs


def _config(config_cls: type, args: argparse.Namespace, **extra):
    """``config_cls`` from the parsed options that name its fields (lists become tuples), validated."""
    names = {f.name for f in dataclasses.fields(config_cls)}
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in vars(args).items() if k in names}
    return _checked(lambda: config_cls(**values, **extra))


def parse_size(text: str) -> tuple[int, int]:
    """Parse ``"HxW"`` (e.g. ``"480x640"``) into ``(H, W)``."""
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected HxW such as 480x640; got {text!r}") from err
    if h <= 0 or w <= 0:
        raise argparse.ArgumentTypeError(f"image size must be positive; got {text!r}")
    return h, w


# The loggers whose INFO lines the command line shows; everything else (onnx_ir's passes, PyOpenGL's
# accelerate notice, ...) shows from WARNING up, or everything with -v.
OWN_LOGGERS = ("fewt", "fewt_policy", "freqattn", "sim_tasks")


def init_logging(verbose: bool = False) -> None:
    """Configure logging once, for the command line: INFO from our own loggers, WARNING from the rest."""
    logging.basicConfig(level=logging.DEBUG if verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    if not verbose:
        for name in OWN_LOGGERS:
            logging.getLogger(name).setLevel(logging.INFO)


def _cmd_blocks(args: argparse.Namespace) -> int:
    import torch

    from freqattn.analysis.report import BlockReportConfig, block_report, format_table

    cfg = _config(BlockReportConfig, args)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    rows = block_report(cfg.image_size, batch_size=cfg.batch_size, repeats=cfg.repeats)
    print(format_table(rows, cfg.image_size, cfg.batch_size))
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
    from .train import TrainConfig, format_summary, train

    cfg = _config(TrainConfig, args, overrides=dict(args.set or []))
    _checked(cfg.policy_config)  # an unknown or invalid --set fails here, before anything starts
    print(format_summary(train(cfg)))
    return 0


def _cmd_record(args: argparse.Namespace) -> int:
    from sim_tasks.recording import RecordConfig, record, write_video

    cfg = _config(RecordConfig, args)
    summary = record(cfg)
    print(summary.format())
    if args.write_video:
        path = write_video(f"{args.out}/episode_0.hdf5", f"{args.out}/episode_0.mp4")
        print(f"video: {path}")
    return 0


def _cmd_video(args: argparse.Namespace) -> int:
    from sim_tasks.recording import write_video

    print(write_video(args.episode, args.out, camera=args.camera, stride=args.stride))
    return 0


def _cmd_eval(args: argparse.Namespace) -> int:
    from .evaluate import EvalConfig, evaluate, format_result

    cfg = _config(EvalConfig, args)
    result = evaluate(cfg)
    print(format_result(result))
    print(f"result: {result['path']}")
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from .export import ExportConfig, export

    cfg = _config(ExportConfig, args)
    result = export(cfg)
    diff = f"; onnxruntime max |diff| vs torch {result['max_abs_diff']:.2g}" if "max_abs_diff" in result else ""
    if result["dynamic_image_size"]:
        h, w = result["min_image_size"]
        sizes = ", ".join(f"{a}x{b}" for a, b in result.get("checked_sizes", []))
        diff += f" at {sizes}; image size dynamic from {h}x{w} up"
    print(f"{result['path']}: inputs {', '.join(result['inputs'])} -> actions (B, {result['chunk'][0]}, "
          f"{result['chunk'][1]}){diff}")
    return 0


def _cmd_convert(args: argparse.Namespace) -> int:
    from .lerobot_io import ConvertConfig, convert_to_lerobot

    cfg = _config(ConvertConfig, args)
    print(f"LeRobotDataset: {convert_to_lerobot(cfg)} (--dataset.repo_id={cfg.repo_id} --dataset.root=...)")
    return 0


def _cmd_flops(args: argparse.Namespace) -> int:
    from .analysis.flops_table import FlopsConfig, format_cost_table, policy_costs, write_cost_tables
    from .presets import make_config

    cfg = _config(FlopsConfig, args)
    size = cfg.image_size or _checked(lambda: make_config(cfg.presets[0], cfg.scale)).image_size
    rows = _checked(lambda: policy_costs(cfg.presets, size, cfg.scale))
    print(format_cost_table(rows, size))
    if cfg.out:
        paths = write_cost_tables(rows, size, cfg.out)
        print("written:", ", ".join(paths.values()))
    return 0


def _cmd_gradcam(args: argparse.Namespace) -> int:
    from .analysis.gradcam import GradCamConfig, episode_observation, gradcam_panel
    from .train import load_policy

    run = _config(GradCamConfig, args)
    policies = [load_policy(c) for c in run.ckpt]
    cfg = policies[0].config
    if run.camera not in cfg.cameras:
        raise UsageError(f"--camera {run.camera!r} is not one of the policy's cameras {cfg.cameras}")
    obs = episode_observation(run.episode, cfg, run.frame)
    names = run.names or [c.split("/")[-2] if "/" in c else c for c in run.ckpt]
    out = gradcam_panel(list(zip(names, policies)), obs, run.out, cfg.cameras.index(run.camera), run.target,
                        method=run.method)
    print(out)
    return 0


def _cmd_plots(args: argparse.Namespace) -> int:
    from .analysis.plots import (
        PlotsConfig,
        alpha_history,
        plot_alpha,
        plot_success_distributions,
        plot_training_curves,
    )

    cfg = _config(PlotsConfig, args)
    runs = dict(r.split("=", 1) if "=" in r else (r.rstrip("/").split("/")[-1], r) for r in cfg.runs)
    if runs:
        print(plot_training_curves(runs, f"{cfg.out}/training_curves.png"))
        alphas = {k: h for k, v in runs.items() if (h := alpha_history(v))}
        if alphas:
            print(plot_alpha(alphas, f"{cfg.out}/alpha.png"))
    if cfg.evals:
        groups: dict[str, list[str]] = {}
        for item in cfg.evals:
            label, _, path = item.partition("=")
            groups.setdefault(label, []).append(path)
        print(plot_success_distributions(groups, f"{cfg.out}/success_rates.png"))
    return 0


def _cmd_quickstart(args: argparse.Namespace) -> int:
    from .quickstart import QuickstartConfig, quickstart

    cfg = _config(QuickstartConfig, args)
    res = quickstart(cfg)
    print(f"report: {res['report']['markdown']} and {res['report']['html']}")
    return 0


def _add_blocks(sub) -> None:
    from freqattn.analysis.report import BlockReportConfig

    p = sub.add_parser("blocks", help="params, FLOPs and CPU latency of each block inside a timm ResNet18")
    _options(p, BlockReportConfig, image_size=dict(type=parse_size, metavar="HxW"), batch_size=dict(type=int),
             repeats=dict(type=int), threads=dict(type=int))
    p.set_defaults(func=_cmd_blocks)


def _add_train(sub) -> None:
    from .presets import PRESETS, RECIPES
    from .train import TrainConfig

    p = sub.add_parser("train", help="train a preset on ACT-layout HDF5 episodes or a LeRobotDataset")
    recipe = "; ".join(f"{k}: {v.description}" for k, v in RECIPES.items())
    _options(p, TrainConfig,
             data=dict(help="directory of episode_*.hdf5, or a LeRobotDataset root"),
             preset=dict(choices=sorted(PRESETS)),
             scale=dict(flags=["--recipe", "--scale"], choices=["auto", *sorted(RECIPES)],
                        help=f"the recipe; auto: full where CUDA is available, else cpu. {recipe}"),
             steps=dict(type=int, help="gradient steps (default: the recipe's)"),
             schedule_steps=dict(type=int, help="lay the lr schedule out over this many steps and stop after "
                                 "--steps of it (default: --steps)"),
             max_train_seconds=dict(type=float, help="stop where the run's training seconds reach this, writing "
                                    "last.safetensors there; the lr schedule is unchanged (default: no limit)"),
             out={}, seed=dict(type=int),
             batch_size=dict(type=int, help="per-process batch size (default: the policy config's)"),
             val_every=dict(type=int), save_every=dict(type=int),
             val_fraction=dict(type=float, help="episodes held out for the validation loss (default: the recipe's)"),
             keep_every=dict(type=int, help="also keep OUT/step_<n>.safetensors every N steps "
                             "(default: only best and last)"),
             log_every=dict(type=int), num_workers=dict(flags=["--workers"], type=int, help="DataLoader workers"),
             bf16=dict(action=argparse.BooleanOptionalAction,
                       help="bfloat16 autocast (default: the recipe's, where the hardware has native bf16)"),
             channels_last=dict(action=argparse.BooleanOptionalAction, help="NHWC backbone (default: the recipe's)"),
             compile=dict(action="store_true", help="torch.compile the network"),
             share_cpu=dict(action=argparse.BooleanOptionalAction,
                            help="on a CPU, train on the cores other processes leave free"),
             device=dict(choices=["auto", "cpu", "cuda"]),
             resume=dict(action="store_true", help="continue from OUT/last.safetensors (or a legacy last.pt)"),
             overwrite=dict(action="store_true", help="start again in an OUT that holds a run, replacing it "
                            "(without this or --resume such an OUT is refused)"),
             resize=dict(action="store_true", help="resize episodes recorded at another size to the policy's "
                         "image_size (without it such data is refused)"),
             backbone_weights=dict(metavar="FILE", help="a local ImageNet weight file for the backbone, in timm's "
                                   "key layout: the full recipe without internet (default: none, the weights "
                                   "come from the Hugging Face hub or its cache)"))
    p.add_argument("--set", type=parse_override, action="append", metavar="KEY=VALUE",
                   help="override a policy config field (JSON value), repeatable "
                   "(default: the preset's and recipe's values)")
    p.set_defaults(func=_cmd_train)


def _add_record(sub) -> None:
    from sim_tasks.recording import RecordConfig

    p = sub.add_parser("record", help="record scripted demonstrations of a sim task")
    _options(p, RecordConfig, task={}, episodes=dict(type=int), out={}, cameras=dict(nargs="+"),
             image_size=dict(flags=["--size", "--image-size"], type=parse_size, help="HxW"),
             workers=dict(type=int), compression=dict(type=lambda t: None if t == "none" else t,
                                                       help="image compression: gzip, lzf or none (default: none)"),
             seed=dict(type=int, help="first seed to try"))
    p.add_argument("--video", dest="write_video", action="store_true", help="also write OUT/episode_0.mp4")
    p.set_defaults(func=_cmd_record)


def _add_video(sub) -> None:
    p = sub.add_parser("video", help="write an mp4 or gif of a recorded episode")
    p.add_argument("episode", help="path of an episode_*.hdf5")
    p.add_argument("out", help="output .mp4 or .gif")
    p.add_argument("--camera", default=None, help="camera to show (default: the episode's first)")
    p.add_argument("--stride", type=int, default=1, help="keep every n-th frame")
    p.set_defaults(func=_cmd_video)


def _add_eval(sub) -> None:
    from .evaluate import EvalConfig

    p = sub.add_parser("eval", help="roll out a checkpoint in a sim task")
    _options(p, EvalConfig, ckpt={}, task={}, episodes=dict(type=int), seed=dict(type=int),
             workers=dict(type=int),
             video_dir=dict(flags=["--video"], metavar="DIR",
                            help="write an mp4 of the first rollout here (default: no video)"),
             out=dict(help="JSON result path (default: eval_<task>_<seed>.json beside the checkpoint)"),
             temporal_ensemble_coeff=dict(flags=["--temporal-ensemble"], type=float, metavar="K",
                                          help="temporal ensembling with weights exp(-K i) (ACT: 0.01; "
                                          "default: the checkpoint's setting)"),
             n_action_steps=dict(flags=["--chunk-queue"], type=int, metavar="N",
                                 help="chunk queue: execute N actions of each chunk (ACT without ensembling: 100; "
                                 "default: the checkpoint's setting)"))
    p.set_defaults(func=_cmd_eval)


def _add_export(sub) -> None:
    from .export import ExportConfig

    p = sub.add_parser("export", help="export a checkpoint's inference graph (z = 0, normalisation inside) to ONNX")
    _options(p, ExportConfig, ckpt={}, out=dict(help="the .onnx file"), opset=dict(type=int),
             tolerance=dict(type=float, help="largest onnxruntime-vs-torch difference accepted"),
             dynamic_image_size=dict(action=argparse.BooleanOptionalAction, default=False,
                                     help="symbolic image height and width too (the batch axis always is; "
                                     "default: --no-dynamic-image-size)"),
             check=dict(action=argparse.BooleanOptionalAction, help="compare onnxruntime with PyTorch"))
    p.set_defaults(func=_cmd_export)


def _add_convert(sub) -> None:
    from .lerobot_io import ConvertConfig

    p = sub.add_parser("convert", help="write ACT-layout HDF5 episodes as a LeRobotDataset (v3.0, LeRobot's writer)")
    _options(p, ConvertConfig, data={}, out={}, repo_id={}, task={}, fps=dict(type=int),
             videos=dict(action=argparse.BooleanOptionalAction), vcodec={})
    p.set_defaults(func=_cmd_convert)


def _add_flops(sub) -> None:
    from .analysis.flops_table import FlopsConfig
    from .presets import PRESETS, RECIPES

    p = sub.add_parser("flops", help="parameters and FLOPs per preset (Table I)")
    _options(p, FlopsConfig, presets=dict(nargs="+", choices=sorted(PRESETS), metavar="PRESET"),
             image_size=dict(type=parse_size, metavar="HxW"), scale=dict(flags=["--recipe", "--scale"],
                                                                         choices=sorted(RECIPES)), out={})
    p.set_defaults(func=_cmd_flops)


def _add_gradcam(sub) -> None:
    from .analysis.gradcam import CAM_METHODS, GradCamConfig

    p = sub.add_parser("gradcam", help="Grad-CAM panel of checkpoints on a recorded frame (Fig. 3)")
    _options(p, GradCamConfig, ckpt=dict(nargs="+"), names=dict(nargs="+"), episode={}, frame=dict(type=int),
             camera={}, target={}, method=dict(choices=CAM_METHODS), out={})
    p.set_defaults(func=_cmd_gradcam)


def _add_plots(sub) -> None:
    from .analysis.plots import PlotsConfig

    p = sub.add_parser("plots", help="training curves, alpha (Fig. 6) and success-rate distributions (Fig. 8)")
    _options(p, PlotsConfig, runs=dict(nargs="*"), evals=dict(nargs="*"), out={})
    p.set_defaults(func=_cmd_plots)


def _add_quickstart(sub) -> None:
    from .quickstart import QuickstartConfig

    p = sub.add_parser("quickstart", help="FEWT end to end on a CPU: record, train, evaluate, report")
    _options(p, QuickstartConfig, task={}, budget_minutes=dict(type=float), out={}, seed=dict(type=int),
             workers=dict(type=int),
             presets=dict(nargs="+", help="policies to train (default: what the budget fits)"))
    p.set_defaults(func=_cmd_quickstart)


_COMMANDS = (_add_blocks, _add_train, _add_record, _add_video, _add_eval, _add_export, _add_convert, _add_flops,
             _add_gradcam, _add_plots, _add_quickstart)


def _version() -> str:
    from freqattn import __version__

    return __version__


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``fewt``: one builder per command; config-backed options take their defaults
    from the config dataclasses (:func:`_options`)."""
    parser = _Parser(prog="fewt", description="FEWT / freqattn command line")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging and tracebacks")
    parser.add_argument("--version", action="version", version=f"fewt {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for add in _COMMANDS:
        add(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``fewt`` console script.

    An expected error prints one line, ``fewt <command>: error: <message>``, and exits with 2 for a
    usage error (a value that cannot work, found before anything starts) or 1 for a runtime error
    (missing or damaged data or checkpoint, a failed run). Ctrl-C prints ``fewt <command>: interrupted``
    and exits with 130, the shell's code for it (a training run has saved the step it reached by then).
    ``-v`` adds the traceback.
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
    except KeyboardInterrupt:
        if args.verbose:
            logging.getLogger("fewt").exception("traceback")
        print(f"fewt {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
