"""The `maskcontrol` command line: one thin subcommand per library function.

Bad input (an `InputError`, a missing file) prints one line on stderr and exits with code 2, no traceback.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Callable
from pathlib import Path

from maskcontrol.errors import InputError, one_line

logger = logging.getLogger("maskcontrol")

Handler = Callable[[argparse.Namespace], None]
MODEL_ENV = "MASKCONTROL_MODEL"  # the model folder of every command without --model, when set
MODEL_HELP = f"model folder (default: ${MODEL_ENV} if set, else the bundled model)"


def _out(message: str) -> None:
    sys.stdout.write(message + "\n")


def _err(message: str) -> None:
    sys.stderr.write(message + "\n")
    sys.stderr.flush()


# ------------------------------------------------------------------------------------------------------------
# motion files


def cmd_convert(args: argparse.Namespace) -> None:
    from maskcontrol.motion.io import convert_motion

    written = convert_motion(args.input, args.to, args.output, fps=args.fps)
    _out(f"wrote {written}")


def cmd_render(args: argparse.Namespace) -> None:
    from maskcontrol.motion.io import load_motion
    from maskcontrol.motion.render import check_top_view_path, plot_top_view, render_animation

    if args.top_view:
        check_top_view_path(args.top_view)  # before the video is written
    motion = load_motion(args.motion)
    targets = None
    if args.control:
        from maskcontrol.generation.control import load_control

        targets = load_control(args.control).as_dense(len(motion.joints))
    render_animation(motion.joints, args.output, title=args.title, targets=targets)
    _out(f"wrote {args.output}")
    if args.top_view:
        plot_top_view(motion.joints, args.top_view, targets=targets, title=args.title)
        _out(f"wrote {args.top_view}")


def cmd_demo(args: argparse.Namespace) -> None:
    from maskcontrol.apps.demo import run_demo

    for path in run_demo(Path(args.out), example=args.example, model_dir=args.model):
        _out(f"wrote {path}")


# ------------------------------------------------------------------------------------------------------------
# models


def cmd_train(args: argparse.Namespace) -> None:
    import torch

    from maskcontrol.eval.evaluator_training import evaluator_stage
    from maskcontrol.training.loop import TrainConfig, fit, init_distributed
    from maskcontrol.training.stages import (
        STAGE_DEFAULTS,
        build_stage,
        check_num_layers,
        parse_joint_list,
    )

    defaults = dict(STAGE_DEFAULTS[args.stage])
    overrides = {
        "steps": args.steps,
        "batch_size": args.batch_size,
        "lr": args.lr,
        "warmup_steps": args.warmup,
        "eval_every": args.eval_every,
        "save_every": args.save_every,
        "log_every": args.log_every,
    }
    defaults.update({k: v for k, v in overrides.items() if v is not None})
    try:  # checked before the stage loads its data (minutes)
        config = TrainConfig(seed=args.seed, **defaults)
    except ValueError as error:
        raise InputError(str(error)) from None
    env = init_distributed(args.device)
    torch.manual_seed(args.seed)  # the initial weights (torch seeds each process at random otherwise)
    if args.stage == "evaluator":  # the evaluator is the evaluation layer's model, trained by the same loop
        check_num_layers(args.stage, args.layers)
        task = evaluator_stage(Path(args.data), args.preset)
    else:
        task = build_stage(
            args.stage,
            Path(args.data),
            Path(args.model),
            preset_name=args.preset,
            text_encoder=args.text_encoder,
            control_mode=args.mode,
            control_joints=parse_joint_list(args.joints),
            logits_weight=args.logits_weight,
            motion_weight=args.motion_weight,
            motion_decode=args.motion_decode,
            control_velocity_channels=args.velocity_channels,
            loss_on=args.loss_on,
            num_layers=args.layers,
            generated=args.generated,
        )
    if args.init_from:
        if args.resume:
            raise InputError("--init-from starts a new run; it cannot be combined with --resume")
        from maskcontrol.models.checkpoint import init_weights_from

        adapt = getattr(task, "adapt_initial_weights", None)  # e.g. a control branch given more inputs
        init_weights_from(task.module, task.config, Path(args.init_from), adapt=adapt)
    if args.stage == "decoder" and env.world_size > 1:
        raise InputError("the decoder stage runs in one process (start it without torchrun)")
    metrics = fit(
        task,
        config,
        Path(args.model) / getattr(task, "component", args.stage),
        resume=args.resume,
        distributed=env,
        progress=not args.quiet,
        stage=args.stage,
    )
    if env.is_main:
        _out("final validation: " + " ".join(f"{k}={v:.4g}" for k, v in metrics.items()))


def _output_options(args: argparse.Namespace) -> dict:
    """The keyword arguments every generating command passes to its folder writer."""
    from maskcontrol.apps.folders import BvhOptions

    return {
        "model_dir": args.model,
        "seed": args.seed,
        "schedule": args.schedule,
        "video": not args.no_video,
        "finish": not args.no_finish,
        "bvh": BvhOptions(args.bvh_fps, args.bvh_units),
        "device": args.device,
        "progress": not args.quiet,
    }


def cmd_generate(args: argparse.Namespace) -> None:
    if args.length is not None:  # a bad length answers before the model's imports (torch: seconds)
        from maskcontrol.motion.skeleton import validate_length

        validate_length(args.length)
    from maskcontrol.apps.folders import generate_to_folder

    paths = generate_to_folder(
        args.text,
        Path(args.out),
        length=args.length,
        control=args.control,
        objective=args.objective,
        use_control_branch=not args.no_control_branch,
        num_samples=args.num_samples,
        skeleton=args.skeleton,
        **_output_options(args),
    )
    for path in paths:
        _out(f"wrote {path}")


def cmd_evaluate(args: argparse.Namespace) -> None:
    from maskcontrol.eval.loop import run_evaluation

    result = run_evaluation(
        args.protocol,
        args.data,
        model_dir=args.model,
        repeats=args.repeats,
        density=args.density,
        limit=args.limit,
        batch_size=args.batch_size,
        schedule=args.schedule,
        finish=not args.no_finish,
        compare_finish=args.compare_finish,
        seed=args.seed,
        split=args.split,
        out=args.out,
        markdown=args.markdown,
        evaluator_path=args.evaluator,
        glove=args.glove,
        device=args.device,
        threads=args.threads,
        multimodality=args.multimodality,
        progress=not (args.no_progress or args.quiet),
    )
    _out(result.to_markdown(details=False).rstrip())
    for path in (args.out, args.markdown):
        if path:
            _out(f"wrote {path}")


def cmd_app(args: argparse.Namespace) -> None:
    from maskcontrol.apps.web import launch_app

    launch_app(
        args.model,
        host=args.host,
        port=args.port,
        max_queue=args.max_queue,
        allow_paper=args.allow_paper,
        examples_dir=args.examples,
    )


def cmd_serve(args: argparse.Namespace) -> None:
    try:
        from maskcontrol.apps.server import serve
    except ImportError as error:  # fastapi / uvicorn come with the app extra
        raise InputError(
            f"maskcontrol serve needs fastapi and uvicorn ({one_line(error)}); "
            "install them with: pip install 'maskcontrol[app]'"
        ) from None

    serve(
        args.model,
        host=args.host,
        port=args.port,
        max_queue=args.max_queue,
        allow_paper=args.allow_paper,
        device=args.device,
    )


def cmd_timeline(args: argparse.Namespace) -> None:
    from maskcontrol.apps.folders import timeline_to_folder

    paths = timeline_to_folder(args.spec, Path(args.out), skeleton=args.skeleton, **_output_options(args))
    for path in paths:
        _out(f"wrote {path}")


def cmd_edit(args: argparse.Namespace) -> None:
    from maskcontrol.apps.folders import edit_to_folder

    paths = edit_to_folder(
        args.motion, args.part, args.text, Path(args.out), span=args.span, **_output_options(args)
    )
    for path in paths:
        _out(f"wrote {path}")


# ------------------------------------------------------------------------------------------------------------
# data


def cmd_data_synth(args: argparse.Namespace) -> None:
    from maskcontrol.data.synth.writer import synthesize_dataset

    synthesize_dataset(
        Path(args.out), n=args.n, seed=args.seed, workers=args.workers, progress=not args.quiet
    )
    _out(f"wrote {args.n} clips to {args.out}")


def cmd_data_stats(args: argparse.Namespace) -> None:
    from maskcontrol.data.synth.stats import dataset_stats, format_stats

    _out(format_stats(dataset_stats(Path(args.dir))))


def cmd_data_import(args: argparse.Namespace) -> None:
    from maskcontrol.data.bvh_import import import_bvh_dataset

    count = import_bvh_dataset(Path(args.bvh), Path(args.captions), Path(args.out))
    _out(f"imported {count} clips to {args.out}")


# ------------------------------------------------------------------------------------------------------------
# benchmark


def cmd_bench(args: argparse.Namespace) -> None:
    from maskcontrol.eval.bench import bench, format_markdown

    if args.length == "clip":
        length = None
    else:
        try:
            length = int(args.length)
        except ValueError:
            raise InputError(f"--length must be a number of frames or 'clip', got {args.length!r}") from None
    result = bench(
        model_dir=args.model,
        preset_name=args.preset,
        data_dir=args.data,
        samples=args.samples,
        length=length,
        cases=args.cases,
        schedules=args.schedules,
        batch_sizes=args.batch_sizes,
        batch_repeats=args.batch_repeats,
        paper_batch_scale=args.paper_batch_scale,
        threads=args.threads,
        device=args.device,
        seed=args.seed,
        finish=not args.no_finish,
        out=args.out,
        markdown=args.markdown,
        progress=None if args.quiet else _err,
    )
    _out(format_markdown(result))
    for path in (args.out, args.markdown):
        if path:
            _out(f"wrote {path}")


# ------------------------------------------------------------------------------------------------------------


class _Parser(argparse.ArgumentParser):
    """Usage errors (a bad option value, a missing argument) as one line on stderr with exit code 2, like
    every other bad input; subcommand parsers inherit this class."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"error: {self.prog}: {one_line(message)} (see {self.prog} --help)\n")


def _add_generation_options(p: argparse.ArgumentParser) -> None:
    """The options every generating command shares."""
    p.add_argument("--model", default=None, help=MODEL_HELP)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--schedule", default="fast", help="logits optimisation: fast (default), accurate, paper or none"
    )
    p.add_argument("--no-video", action="store_true", help="skip the mp4")
    p.add_argument(
        "--no-finish",
        action="store_true",
        help="skip the rig solve (the ablation): the decoder's joints, an IK-fitted BVH",
    )
    p.add_argument(
        "--bvh-fps", type=float, default=20.0, help="frame rate of motion.bvh (resampled), e.g. 24, 30"
    )
    p.add_argument("--bvh-units", default="m", choices=["m", "cm", "mm"], help="length unit of motion.bvh")
    p.add_argument("--device", default="cpu")


def _add_skeleton_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--skeleton",
        default=None,
        help="a BVH whose skeleton (bone lengths, rest offsets, joint names) the motion is solved on",
    )


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="maskcontrol", description="Controllable text-to-human-motion generation (MaskControl)."
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bars or progress lines")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = commands.add_parser("convert", help="convert a motion between joints .npy, features .npy and .bvh")
    p.add_argument("input", help="a .npy of joints (T, 22, 3) or features (T, 263), or a .bvh")
    p.add_argument("--to", required=True, choices=["joints", "features", "bvh"])
    p.add_argument("-o", "--output", required=True, help="output file")
    p.add_argument("--fps", type=float, default=None, help="frame rate of a .npy input (default 20)")
    p.set_defaults(handler=cmd_convert)

    p = commands.add_parser("render", help="render a motion as a 3D stick-figure animation (mp4 or gif)")
    p.add_argument("motion", help="a .npy of joints or features, or a .bvh")
    p.add_argument("-o", "--output", required=True, help="out.mp4 or out.gif")
    p.add_argument("--top-view", default=None, help="also write a top-view trajectory plot (.png or .pdf)")
    p.add_argument("--control", default=None, help="a control spec (.json or .npy) to draw as targets")
    p.add_argument("--title", default=None)
    p.set_defaults(handler=cmd_render)

    p = commands.add_parser("demo", help="run the demo on the embedded example")
    p.add_argument("--out", default="demo_output", help="output folder")
    p.add_argument("--example", default="examples", help="the examples folder")
    p.add_argument("--model", default=None, help=MODEL_HELP)
    p.set_defaults(handler=cmd_demo)

    p = commands.add_parser(
        "train", help="train one stage: tokenizer, transformer, residual, control, evaluator, decoder"
    )
    p.add_argument(
        "stage",
        choices=["tokenizer", "transformer", "residual", "control", "evaluator", "decoder"],
        help="decoder: fine-tune the tokenizer's decoder in place to plant the feet of generated motion",
    )
    p.add_argument("--data", required=True, help="a dataset folder in the HumanML3D layout")
    p.add_argument("--model", required=True, help="the model folder (each stage adds its component)")
    p.add_argument("--preset", default="small", choices=["tiny", "small", "paper"], help="model size")
    p.add_argument("--steps", type=int, default=None, help="optimisation steps (default per stage)")
    p.add_argument(
        "--layers",
        type=int,
        default=None,
        help="encoder layers of the transformer or residual stage (default: the preset's)",
    )
    p.add_argument("--batch-size", type=int, default=None, help="global batch size (default per stage)")
    p.add_argument("--lr", type=float, default=None)
    p.add_argument("--warmup", type=int, default=None, help="warm-up steps")
    p.add_argument("--eval-every", type=int, default=None)
    p.add_argument("--save-every", type=int, default=None)
    p.add_argument("--log-every", type=int, default=None)
    p.add_argument("--seed", type=int, default=3407)
    p.add_argument("--resume", action="store_true", help="continue from the stage's last checkpoint")
    p.add_argument(
        "--init-from",
        default=None,
        help="start from the weights of this component folder (e.g. a bundled model's transformer)",
    )
    p.add_argument("--device", default=None, help="cpu or cuda (default: cuda if available)")
    p.add_argument("--text-encoder", default="minilm", help="minilm (default) or clip:/path/to/local/clip")
    p.add_argument("--mode", default="mixed", help="control: trajectory, random, cross or mixed")
    p.add_argument("--joints", default="all", help="control: controllable joints (all, standard, or names)")
    p.add_argument("--logits-weight", type=float, default=0.5, help="control: logits-consistency weight")
    p.add_argument("--motion-weight", type=float, default=0.5, help="control: motion-consistency weight")
    p.add_argument(
        "--motion-decode",
        default="expected",
        choices=["expected", "sampled"],
        help="control: the motion-consistency loss on the DES expectation (paper) or on a sampled token "
        "sequence (straight-through)",
    )
    p.add_argument(
        "--velocity-channels",
        action="store_true",
        help="control: the branch also reads the targets' and residuals' velocities (m/s); --init-from a "
        "branch without them widens it (zero weights: the same function at the start)",
    )
    p.add_argument(
        "--loss-on",
        default="masked",
        choices=["masked", "all"],
        help="transformer: CE on masked tokens (MoMask) or on all tokens (logits consistency)",
    )
    p.add_argument(
        "--generated",
        type=int,
        default=1536,
        help="decoder: token sequences sampled from the folder's transformers to train on",
    )
    p.set_defaults(handler=cmd_train)

    p = commands.add_parser("generate", help="generate motions from text, with optional joint control")
    p.add_argument("text", help="the text prompt")
    p.add_argument("--length", type=int, default=None, help="frames (40..196; default: the control's or 120)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument(
        "--control", default=None, help="control spec: .json or .npy (T, 22, 3) with NaN where free"
    )
    p.add_argument(
        "--objective", default=None, help="objective spec .json, a preset name, or module:function"
    )
    p.add_argument("--no-control-branch", action="store_true", help="ablation: skip the logits regularizer")
    p.add_argument("--num-samples", type=int, default=1, help="motions to generate (batched)")
    _add_generation_options(p)
    _add_skeleton_option(p)
    p.set_defaults(handler=cmd_generate)

    p = commands.add_parser("evaluate", help="evaluate a model on a benchmark protocol (paper Tab. 2-5)")
    p.add_argument(
        "--protocol",
        required=True,
        help="t2m, pelvis, left_foot, ..., random, all, cross, "
        "all22, tab5, upper_body_edit, hsi_head_height, hsi_barrier, hsi_square",
    )
    p.add_argument("--data", required=True, help="a dataset folder in the HumanML3D layout")
    p.add_argument("--model", default=None, help=MODEL_HELP)
    p.add_argument("--repeats", default=None, help="passes over the split (default: the protocol's, 10)")
    p.add_argument("--density", default=None, help="1, 2, 5, 25%%, all or mixed (default: the protocol's)")
    p.add_argument("--limit", default=None, help="only the first N samples (smoke runs)")
    p.add_argument("--batch-size", default="32", help="samples per generation call")
    p.add_argument(
        "--schedule", default="fast", help="logits optimisation: fast (default), accurate, paper or none"
    )
    p.add_argument("--seed", default="0")
    p.add_argument("--split", default="test")
    p.add_argument("--out", default=None, help="write every number as JSON here")
    p.add_argument("--markdown", default=None, help="write the table(s) as markdown here")
    p.add_argument(
        "--evaluator", default=None, help="evaluator folder or official finest.tar (default: MODEL/evaluator)"
    )
    p.add_argument("--glove", default=None, help="GloVe folder (our_vab_*) for the official evaluator")
    p.add_argument("--multimodality", action="store_true", help="also compute multimodality (expensive)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument(
        "--no-finish", action="store_true", help="measure the decoder's motion, without the rig solve"
    )
    p.add_argument(
        "--compare-finish",
        action="store_true",
        help="also a row per method from the same motions before their rig solve (paired)",
    )
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", default=None, help="torch CPU threads (default: torch's)")
    p.set_defaults(handler=cmd_evaluate)

    p = commands.add_parser("app", help="serve the web app (Gradio) on this machine")
    p.add_argument("--model", default=None, help=MODEL_HELP)
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default: loopback only)")
    p.add_argument("--port", type=int, default=7860)
    p.add_argument("--max-queue", type=int, default=32, help="requests that may wait in the queue")
    p.add_argument("--allow-paper", action="store_true", help="offer the slow 'paper' optimisation schedule")
    p.add_argument("--examples", default=None, help="examples folder for the presets (default: ./examples)")
    p.set_defaults(handler=cmd_app)

    p = commands.add_parser(
        "serve", help="serve a local HTTP JSON API that keeps the model loaded (POST /generate, /docs)"
    )
    p.add_argument("--model", default=None, help=MODEL_HELP)
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to bind (default 127.0.0.1: this machine only); other machines can reach the server "
        "only with an explicit --host 0.0.0.0 (no authentication: anyone who reaches it can generate)",
    )
    p.add_argument("--port", type=int, default=8000, help="port (default 8000; 0: any free port)")
    p.add_argument(
        "--max-queue", type=int, default=32, help="requests that may wait behind the running one (then 503)"
    )
    p.add_argument("--allow-paper", action="store_true", help="offer the slow 'paper' optimisation schedule")
    p.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")
    p.set_defaults(handler=cmd_serve)

    p = commands.add_parser("timeline", help="generate a body-part timeline (prompts per part and span)")
    p.add_argument("spec", help="timeline .json: length_seconds and entries {text, part, start, end}")
    p.add_argument("--out", required=True, help="output folder")
    _add_generation_options(p)
    _add_skeleton_option(p)
    p.set_defaults(handler=cmd_timeline)

    p = commands.add_parser("edit", help="regenerate one body part of a motion from text, keeping the rest")
    p.add_argument("motion", help="the motion: .npy joints (T, 22, 3) or features (T, 263), or .bvh")
    p.add_argument("text", help="what the edited part does")
    p.add_argument(
        "--part",
        required=True,
        help="body part: whole_body, lower_body, upper_body, left_arm, "
        "right_arm, left_leg, right_leg, spine_head (or several joined by '+')",
    )
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument(
        "--span",
        type=float,
        nargs=2,
        default=None,
        metavar=("START", "END"),
        help="edit only this time span, in seconds (default: the whole motion)",
    )
    _add_generation_options(p)
    p.set_defaults(handler=cmd_edit)

    data = commands.add_parser("data", help="datasets: synthesize, inspect, import").add_subparsers(
        dest="data_command", required=True, metavar="DATA_COMMAND"
    )
    p = data.add_parser("synth", help="write a procedural motion dataset in the HumanML3D layout")
    p.add_argument("--out", required=True)
    p.add_argument("--n", type=int, required=True, help="number of clips")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=None, help="processes (default: up to 2)")
    p.set_defaults(handler=cmd_data_synth)
    p = data.add_parser("stats", help="print counts, lengths, speeds, vocabulary and skating of a dataset")
    p.add_argument("dir")
    p.set_defaults(handler=cmd_data_stats)
    p = data.add_parser("import", help="import BVH clips with captions into the HumanML3D layout")
    p.add_argument("--bvh", required=True, help="folder of .bvh files")
    p.add_argument("--captions", required=True, help="file of `name<TAB>caption` lines")
    p.add_argument("--out", required=True)
    p.set_defaults(handler=cmd_data_import)

    p = commands.add_parser(
        "bench", help="benchmark speed and control precision of the optimisation schedules"
    )
    source = p.add_mutually_exclusive_group()
    source.add_argument("--model", default=None, help=MODEL_HELP)
    source.add_argument(
        "--preset",
        default=None,
        choices=["tiny", "small", "paper"],
        help="a randomly initialised model of this size (timing only; errors are meaningless)",
    )
    p.add_argument(
        "--data",
        default=None,
        help="dataset folder: prompts and control targets from its test split (default: synthesized)",
    )
    p.add_argument("--samples", type=int, default=10, help="prompts / target sets (batch 1 runs each once)")
    p.add_argument(
        "--length", default="196", help="frames per motion (multiple of 4), or 'clip' (clip lengths)"
    )
    p.add_argument(
        "--cases",
        default="sparse_pelvis,dense_pelvis,multi_joint",
        help="comma list of sparse_pelvis, dense_pelvis, multi_joint, wrists",
    )
    p.add_argument("--schedules", default="paper,fast", help="comma list of schedules (paper, fast, none)")
    p.add_argument("--batch-sizes", default="1,32", help="comma list of batch sizes")
    p.add_argument("--batch-repeats", type=int, default=1, help="calls per batch size above 1")
    p.add_argument(
        "--paper-batch-scale",
        type=float,
        default=1.0,
        help="time the paper schedule at batch > 1 with this fraction of its iterations and "
        "extrapolate (e.g. 0.1; its errors then come from batch 1 only)",
    )
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="write the result JSON here (updated after every run)")
    p.add_argument("--markdown", default=None, help="write the Markdown table here")
    p.add_argument("--no-finish", action="store_true", help="time generation without the rig solve")
    p.set_defaults(handler=cmd_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "model", "") is None and os.environ.get(MODEL_ENV):
        args.model = os.environ[MODEL_ENV]  # e.g. your own trained model for every command
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(message)s")
    handler: Handler = args.handler
    try:
        handler(args)
    except InputError as error:
        sys.stderr.write(f"error: {one_line(error)}\n")
        return 2
    except FileNotFoundError as error:
        sys.stderr.write(f"error: file not found: {one_line(error.filename or error)}\n")
        return 2
    except (PermissionError, IsADirectoryError, NotADirectoryError, FileExistsError) as error:
        sys.stderr.write(f"error: {one_line(error.strerror or error)}: {one_line(error.filename)}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\n")
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
