"""`dac-train`: train DAC or a baseline in-process (no DDS; dac_ros.run.trainer.InProcessTrainer).

Usage:
    dac-train --task Hopper-v5 --algorithm dac --demos bags/hopper --steps 100000 --seed 0
    dac-train --task Hopper-v5 --demos bags/hopper --run-id hopper1     # runs/hopper1/, resumable by its id
Like dac-launch, a run writes into runs/<run_id>/ (--output): results.csv, checkpoints/, train_stats.csv; the
default run id is <task>_<algorithm>_s<seed>_<date>-<time> (-2, -3, ... added while that folder exists).
--results, --checkpoint-dir and --train-stats put one file elsewhere ('' turns it off). A run killed midway
resumes from its checkpoint when started again with the same --run-id (or --output or --checkpoint-dir).
The demonstrations and the output folders are checked before anything is built (a bad bag, another task's
bag, an unwritable folder or too little space for a checkpoint: one line, exit code 2).

`--task package.module:make_env` trains a task of the user's own (any Gymnasium id works too), with the
hyperparameters of `--task-config PATH.yaml` (default: <module>.yaml beside the module); the fields the YAML leaves
out come from the nearest Table 1 row, stated in one line at start (docs/tasks.md).

`--seeds 0-4` (or `0,2,5`) trains those seeds of the run as one vectorised model in this process (sac and
dac; dac_ros/run/ensemble.py): each seed writes its own results CSV and checkpoint, in the single-seed formats, at
the paths of --results and --checkpoint-dir with '{seed}' replaced by the seed (or, without '{seed}', '_s<seed>'
added: runs/x.csv -> runs/x_s3.csv); --seed is then ignored.

The flags are generated from the RunConfig fields, so they cannot drift from them: each field is a flag
of its name with '-' for '_' (`--reward-delay`), with the field's default and its docstring as help;
`--steps` is `--total-steps`. `--set FIELD=VALUE ...` overrides fields of the algorithm's config
(`dac_ros.config`), `--threads` sets torch's threads. Every value is checked against its field's type
and range: a bad one ends dac-train with exit code 2 and a message naming the field, the value and the
allowed range (`--set lr=5`: DACConfig.lr: 5.0 is out of range (0.0, 1.0]).

From the first second a progress line on stderr says the run's phase (dac_ros/run/phases.py): the compile, with
the folder its graphs are cached in; the demonstrations loaded; the support estimate at epoch k of rnd_epochs with
its loss; the warm-up; training; each with the time left over the phases still ahead, estimated from measured
rates. On a terminal the line is redrawn every second; otherwise one line per phase and every 10 s.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from dac_ros.config import CONFIGS, RunConfig, config_for, parse_overrides, user_task
from dac_ros.fields import check_value, field_docs, field_types
from dac_ros.ros.schema import RUN_SPECS, describe_spec, public_doc
from dac_ros.run.hooks import RunHooks
from dac_ros.run.phases import use_compile_cache
from dac_ros.tasks import TASKS, TEST_TASKS, is_user_task, set_task_config

ALIASES: dict[str, list[str]] = {"total_steps": ["--steps"]}
"""RunConfig field -> flags it also answers to (listed first in --help)."""
SKIPPED = {"algo"}
"""RunConfig fields without a flag of their own (`algo` comes from --set)."""
OUTPUTS = {"results": "results.csv", "checkpoint_dir": "checkpoints", "train_stats": "train_stats.csv"}
"""RunConfig fields that default to a file or folder in the run's output folder (as dac-launch's)."""


def flags(name: str) -> list[str]:
    """The flags of the RunConfig field `name`: its aliases, then --<name with '-' for '_'>."""
    return [*ALIASES.get(name, []), "--" + name.replace("_", "-")]


def _reader(f: dataclasses.Field, annotation: Any) -> Callable[[str], Any]:
    """argparse type function: the text as the field's type, range-checked (argparse names the flag)."""

    def read(text: str) -> Any:
        try:
            return check_value(text, annotation, f.metadata)
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e)) from None

    read.__name__ = getattr(annotation, "__name__", str(annotation))  # argparse's "invalid <name> value"
    return read


def build_parser() -> argparse.ArgumentParser:
    """The dac-train parser: one flag per RunConfig field (but `algo`), plus --threads and --set."""
    p = argparse.ArgumentParser(
        prog="dac-train",
        description="Train DAC or a baseline in-process (no DDS).",
        epilog=f"--set takes fields of the algorithm's config: "
        f"{', '.join(f'{k}: {c.__name__}' for k, c in CONFIGS.items())} "
        f"(dac_ros/config.py).",
    )
    docs, types_, base = field_docs(RunConfig), field_types(RunConfig), RunConfig()
    p.add_argument(
        "--run-id",
        default="",
        metavar="ID",
        help="the run's id (default: <task>_<algorithm>_s<seed>_<date>-<time>, -2, -3, ... added while its "
        "folder exists); the same id again resumes the run",
    )
    p.add_argument("--output", default="", metavar="DIR", help="the run's folder (default: runs/<run_id>)")
    for f in dataclasses.fields(RunConfig):
        if f.name in SKIPPED:
            continue
        default, metavar = getattr(base, f.name), "N" if types_[f.name] is int else f.name.upper()
        described = describe_spec(RUN_SPECS[f.name], f.name).rsplit(", default ", 1)[0]
        if f.name in OUTPUTS:
            default_text = f"<output>/{OUTPUTS[f.name]}; '' for none"
            default = None
        else:
            default_text = repr(default)
        p.add_argument(
            *flags(f.name),
            dest=f.name,
            type=_reader(f, types_[f.name]),
            default=default,
            metavar=metavar,
            help=f"{public_doc(f.name, docs.get(f.name, ''))} ({described}; default: {default_text})",
        )
    p.add_argument(
        "--task-config",
        default=None,
        metavar="YAML",
        help="hyperparameters of a user task (--task module:callable or a Gymnasium id): TaskSpec fields, "
        "the rest from the nearest Table 1 row (docs/tasks.md; default: <module>.yaml beside the "
        "module, where there is one)",
    )
    p.add_argument("--threads", type=int, default=0, help="torch threads (default: 0, torch's default)")
    p.add_argument(
        "--seeds",
        default="",
        metavar="A-B|A,B,..",
        help="train these seeds as one vectorised model (sac, dac); per-seed results and checkpoints "
        "at the paths with '{seed}' replaced (or '_s<seed>' added)",
    )
    p.add_argument(
        "--set",
        nargs="*",
        action="extend",
        default=[],
        metavar="FIELD=VALUE",
        help="algorithm config overrides, e.g. warmup_steps=1000 use_kl_reward=false",
    )
    p.add_argument(
        "--compile",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="each off-policy update one compiled graph (--set compile=true), or eager (--no-compile); "
        f"default: the algorithm config's, {compile_defaults()}",
    )
    return p


def compile_defaults() -> str:
    """'compiled for dac, sac, ddpgfd; eager for gail, pofd, pofd_bc' from the configs' own defaults (which
    DAC_COMPILE=0 turns to eager)."""
    on = [a for a in CONFIGS if config_for(a, RunConfig.task).compile]
    off = [a for a in CONFIGS if a not in on]
    parts = [f"compiled for {', '.join(on)}"] if on else []
    parts += [f"eager for {', '.join(off)}"] if off else []
    return "; ".join(parts) + (" (eager for every algorithm here: DAC_COMPILE=0)" if not on else "")


class ProgressLine(RunHooks):
    """dac-train's progress line (`dac_ros.run.session.format_progress`) on `stream`: at each new phase, then at
    most every `period` seconds (on a terminal 1 s, redrawn in place; otherwise 10 s, one line each), and a line
    per evaluation."""

    def __init__(self, stream=None, period: float | None = None, prefix: str = "dac-train: "):
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.period = period if period is not None else (1.0 if self.tty else 10.0)
        self.prefix = prefix
        self.phase = ""
        self.shown = -float("inf")
        self.drawn = False  # a line redrawn in place is on the terminal, without its newline

    def on_phase(self, progress: dict) -> None:
        new = progress.get("phase", "") != self.phase
        complete = progress.get("phase") in ("compile", "demonstrations", "support") and progress.get(
            "phase_done", 0
        ) >= progress.get("phase_total", 1)
        self.show(progress, new, complete)

    def on_progress(self, progress: dict) -> None:
        self.show(progress, False)

    def show(self, progress: dict, new_phase: bool, complete: bool = False) -> None:
        """`complete`: the set-up phase is done (compiled, demonstrations loaded, the fit's last epoch): shown."""
        from dac_ros.run.session import format_progress

        now = time.monotonic()
        if not (new_phase or complete) and now - self.shown < self.period:
            return
        self.phase, self.shown = progress.get("phase", ""), now
        line = self.prefix + format_progress(progress)
        if self.tty:
            self.stream.write(("\n" if new_phase and self.drawn else "\r") + line + "\033[K")
            self.drawn = True
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def on_evaluation(self, record) -> None:
        self.end_line()
        self.stream.write(
            f"{self.prefix}evaluation at step {record.env_step:,}: {record.mean_return:.1f} +- "
            f"{record.std_return:.1f} ({len(record.returns)} episodes)\n"
        )
        self.stream.flush()

    def on_close(self) -> None:
        self.end_line()

    def end_line(self) -> None:
        if self.drawn:
            self.stream.write("\n")
            self.drawn = False


def timestamp() -> str:
    return time.strftime("%Y%m%d-%H%M%S")


def output_folder(args: argparse.Namespace) -> tuple[str, Path]:
    """(run id, output folder) of the run; the default run id's folder is created exclusively (-2, -3, ... while
    one exists, as dac-launch does), a given --run-id or --output is kept (a restart resumes there)."""
    if args.run_id or args.output:
        run_id = args.run_id or Path(args.output).name
        return run_id, Path(args.output or Path("runs") / run_id)
    seeds = f"s{args.seeds}" if args.seeds else f"s{args.seed}"
    base = f"{args.task.replace(':', '.')}_{args.algorithm}_{seeds}_{timestamp()}"
    run_id, k = base, 1
    while True:
        folder = Path("runs") / run_id
        try:
            folder.mkdir(parents=True)
            return run_id, folder
        except FileExistsError:
            k += 1
            run_id = f"{base}-{k}"
        except OSError:
            return run_id, folder  # the output check says why, in one line


def run_config(args: argparse.Namespace) -> RunConfig:
    """The RunConfig of parsed arguments; ValueError naming a bad --set field, its value and range."""
    try:
        items = list(args.set) + ([] if getattr(args, "compile", None) is None else [f"compile={args.compile}"])
        algo = parse_overrides(args.algorithm, args.task, items)
    except ValueError as e:
        raise ValueError(f"--set: {e}") from None
    values = {f.name: getattr(args, f.name) for f in dataclasses.fields(RunConfig) if f.name not in SKIPPED}
    values.update({name: values[name] or "" for name in OUTPUTS})  # unset (main fills them in): none
    return RunConfig(**values, algo=algo)


def prepare_task(argv: list[str]) -> str:
    """Before the flags are read: --task-config applied ($DAC_TASK_CONFIG, for this process and its children) and a
    user task resolved (docs/tasks.md), so a bad entry point or YAML is one line. The line saying where the user
    task's hyperparameters come from; '' for a registered task. ValueError with the one line otherwise."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--task", default=RunConfig.task)
    pre.add_argument("--task-config", default=None)
    known, _ = pre.parse_known_args(argv)
    if known.task_config is not None:
        set_task_config(known.task_config)
    if known.task_config and (known.task in TASKS or known.task in TEST_TASKS):
        raise ValueError(
            f"--task-config {known.task_config}: --task {known.task} is a registered task (config.py); "
            f"a task YAML is for a task of your own (module:callable or another Gymnasium id)"
        )
    return user_task(known.task).describe() if is_user_task(known.task) else ""


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        task_line = "" if {"-h", "--help"} & set(argv) else prepare_task(argv)
    except ValueError as e:
        print(f"dac-train: {e}", file=sys.stderr)
        return 2
    a = build_parser().parse_args(argv)  # a bad flag value: argparse's message and exit code 2
    try:
        from dac_ros.numerics import flush_denormals
        from dac_ros.ros import preflight

        flush_denormals()  # before any tensor op, so torch's worker threads inherit the mode
        use_compile_cache()  # before torch's compile reads the folder (dac_ros/run/phases.py)
        seeds = None
        if a.seeds:
            from dac_ros.fields import parse_seeds

            seeds = parse_seeds(a.seeds)
        run_config(a)  # every value checked before any folder is made
        if task_line:
            from dac_ros.envs import checkpointable

            if not checkpointable(a.task):  # (dac_ros.run.simloop saves a MuJoCo state only)
                if a.checkpoint_dir:
                    raise ValueError(
                        f"--checkpoint-dir {a.checkpoint_dir}: task {a.task} is not a MuJoCo "
                        f"environment (no qpos/qvel state), so it cannot be checkpointed; leave it out"
                    )
                a.checkpoint_dir = ""
                task_line += "; not a MuJoCo environment, so no checkpoints"
        run_id, output = output_folder(a)
        for name, default in OUTPUTS.items():
            if getattr(a, name) is None:
                setattr(a, name, str(output / default))
        run = run_config(a)
        count = 0
        if run.demos:
            summary, count = preflight.check_demos(run.demos, run.task, run.demo_trajectories, "--demos ")
            print(f"dac-train: demonstrations {summary}", file=sys.stderr)
        preflight.check_folder(output, "--output")
        if seeds is None:
            preflight.check_outputs(run, {name: getattr(run, name) for name in OUTPUTS}, count)
        else:  # each seed's own paths ('{seed}' replaced, or '_s<seed>'), never a folder named by the template
            from dac_ros.run.ensemble import seed_path

            for s in seeds:
                paths = {name: seed_path(getattr(run, name), s, len(seeds)) for name in OUTPUTS}
                preflight.check_outputs(run, paths, count)
        if task_line:
            print(f"dac-train: {task_line}", file=sys.stderr)
        print(
            f"dac-train: run {run_id}: output {output} (results {run.results or 'none'}, checkpoints "
            f"{run.checkpoint_dir or 'none'}, statistics {run.train_stats or 'none'})",
            file=sys.stderr,
        )
    except ValueError as e:
        print(f"dac-train: {e}", file=sys.stderr)
        return 2
    import torch

    from dac_ros.run.checkpoint import CheckpointError
    from dac_ros.run.evaluation import EvaluationRecord
    from dac_ros.run.trainer import InProcessTrainer

    if a.threads:
        torch.set_num_threads(a.threads)
    per_seed: dict[int | None, list[EvaluationRecord]]
    try:
        if seeds is not None:
            from dac_ros.run.ensemble import EnsembleTrainer

            per_seed = {s: evs for s, evs in EnsembleTrainer(run, seeds, progress=True).train().items()}
        else:
            trainer = InProcessTrainer(run, hooks=[ProgressLine()])
            try:
                per_seed = {None: trainer.train()}
            finally:
                trainer.close()
    except (ValueError, CheckpointError) as e:
        print(f"dac-train: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Ctrl-C: the rows written so far stay, the last checkpoint is where it resumes
        again = "the same command" if (a.output or a.run_id) else f"the same command with --output {output}"
        resume = (
            f"{again} resumes from the last checkpoint in {run.checkpoint_dir}"
            if run.checkpoint_dir
            else "no --checkpoint-dir, so nothing to resume from"
        )
        print(
            f"\ndac-train: interrupted; evaluation rows so far are in {run.results or 'no file'}; {resume}",
            file=sys.stderr,
        )
        return 130
    for seed, evals in per_seed.items():
        for ev in evals:
            row = {
                "env_step": ev.env_step,
                "mean_return": round(ev.mean_return, 2),
                "std_return": round(ev.std_return, 2),
            }
            print(json.dumps(row if seed is None else {"seed": seed, **row}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
