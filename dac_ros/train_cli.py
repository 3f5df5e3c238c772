"""`dac-train`: train DAC or a baseline in-process (no DDS; dac_ros.trainer.InProcessTrainer).

Usage:
    dac-train --task Hopper-v5 --algorithm dac --demos bags/hopper --steps 100000 --seed 0 \
        --results runs/hopper_dac.csv --checkpoint-dir runs/ckpt/hopper_dac_s0
A run killed midway resumes from its checkpoint when started again with the same arguments.

`--seeds 0-4` (or `0,2,5`) trains those seeds of the run as one vectorised model in this process (sac and
dac; dac_ros/ensemble.py): each seed writes its own results CSV and checkpoint, in the single-seed formats, at
the paths of --results and --checkpoint-dir with '{seed}' replaced by the seed (or, without '{seed}', '_s<seed>'
added: runs/x.csv -> runs/x_s3.csv); --seed is then ignored.

The flags are generated from the RunConfig fields, so they cannot drift from them: each field is a flag
of its name with '-' for '_' (`--reward-delay`), with the field's default and its docstring as help;
`--steps` is `--total-steps`. `--set FIELD=VALUE ...` overrides fields of the algorithm's config
(`dac_ros.config`), `--threads` sets torch's threads. Every value is checked against its field's type
and range: a bad one ends dac-train with exit code 2 and a message naming the field, the value and the
allowed range (`--set lr=5`: DACConfig.lr: 5.0 is out of range (0.0, 1.0]).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Callable
from typing import Any

from dac_ros.config import CONFIGS, RunConfig, parse_overrides
from dac_ros.params import check_value, field_docs, field_types

ALIASES: dict[str, list[str]] = {"total_steps": ["--steps"]}
"""RunConfig field -> flags it also answers to (listed first in --help)."""
SKIPPED = {"algo"}
"""RunConfig fields without a flag of their own (`algo` comes from --set)."""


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
    p = argparse.ArgumentParser(prog="dac-train", description="Train DAC or a baseline in-process (no DDS).",
                                epilog=f"--set takes fields of the algorithm's config: "
                                       f"{', '.join(f'{k}: {c.__name__}' for k, c in CONFIGS.items())} "
                                       f"(dac_ros/config.py).")
    docs, types_, base = field_docs(RunConfig), field_types(RunConfig), RunConfig()
    for f in dataclasses.fields(RunConfig):
        if f.name in SKIPPED:
            continue
        default, metavar = getattr(base, f.name), "N" if types_[f.name] is int else f.name.upper()
        p.add_argument(*flags(f.name), dest=f.name, type=_reader(f, types_[f.name]), default=default,
                       metavar=metavar, help=f"{docs.get(f.name, '')} (default: {default!r})")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    p.add_argument("--seeds", default="", metavar="A-B|A,B,..",
                   help="train these seeds as one vectorised model (sac, dac); per-seed results and checkpoints "
                        "at the paths with '{seed}' replaced (or '_s<seed>' added)")
    p.add_argument("--set", nargs="*", action="extend", default=[], metavar="FIELD=VALUE",
                   help="algorithm config overrides, e.g. warmup_steps=1000 use_kl_reward=false")
    p.add_argument("--compile", action=argparse.BooleanOptionalAction, default=None,
                   help="each off-policy update one compiled graph (--set compile=true), or eager (--no-compile); "
                        "default: the config's (eager)")
    return p


def run_config(args: argparse.Namespace) -> RunConfig:
    """The RunConfig of parsed arguments; ValueError naming a bad --set field, its value and range."""
    try:
        items = list(args.set) + ([] if getattr(args, "compile", None) is None else [f"compile={args.compile}"])
        algo = parse_overrides(args.algorithm, args.task, items)
    except ValueError as e:
        raise ValueError(f"--set: {e}") from None
    return RunConfig(**{f.name: getattr(args, f.name) for f in dataclasses.fields(RunConfig)
                        if f.name not in SKIPPED}, algo=algo)


def main(argv: list[str] | None = None) -> int:
    a = build_parser().parse_args(argv)  # a bad flag value: argparse's message and exit code 2
    try:
        from dac_ros.numerics import flush_denormals

        flush_denormals()  # before any tensor op, so torch's worker threads inherit the mode
        run = run_config(a)
        seeds = None
        if a.seeds:
            from dac_ros.ensemble import parse_seeds

            seeds = parse_seeds(a.seeds)
    except ValueError as e:
        print(f"dac-train: {e}", file=sys.stderr)
        return 2
    import torch

    from dac_ros.checkpoint import CheckpointError
    from dac_ros.trainer import InProcessTrainer

    if a.threads:
        torch.set_num_threads(a.threads)
    try:
        if seeds is not None:
            from dac_ros.ensemble import EnsembleTrainer

            per_seed = EnsembleTrainer(run, seeds, progress=True).train()
        else:
            per_seed = {None: InProcessTrainer(run, progress=True).train()}
    except (ValueError, CheckpointError) as e:
        print(f"dac-train: {e}", file=sys.stderr)
        return 2
    for seed, evals in per_seed.items():
        for e in evals:
            row = {"env_step": e.env_step, "mean_return": round(e.mean_return, 2), "std_return": round(e.std_return, 2)}
            print(json.dumps(row if seed is None else {"seed": seed, **row}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
