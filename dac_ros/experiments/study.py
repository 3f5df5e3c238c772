"""The study of the paper's Fig. 1 and Fig. 2: every method on the five delayed tasks (N = 10), 200k
environment steps, five seeds, on Ray Tune; then the figures and the summary tables from the CSVs.

    dac-study --tasks Hopper-v5,HalfCheetah-v5 --methods dac,sac,gail --seeds 0-4 --steps 200000 \
        [--out benchmarks/results/study] [--state runs/study] [--address ray://HOST:10001] \
        [--cpus-per-trial 1] [--gpus-per-trial auto] [--max-concurrent N] [--order seed-major|cheap-first] \
        [--ensemble 1] [--set FIELD=VALUE | METHOD:FIELD=VALUE ...] [--eval-interval 10000 --eval-episodes 10]
    dac-study plot    [--out benchmarks/results/study]     # fig1.png, fig2.png, variants.png, diagnostics.png
    dac-study summary [--out benchmarks/results/study]     # the tables of README.md, between its markers

One Ray Tune trial per (task, method, seed) by default, each the in-process trainer (dac_ros.run.trainer) with its
checkpoint in <state>/<task>/<method>_s<seed>/ckpt/ every 10k steps and its evaluation rows (Section 5.1)
in <out>/<task>/<method>_s<seed>.csv, the learner's statistics (dac_ros/run/train_stats.py: losses, DAC's support
estimate on the replay states and KL reward, the policy's log std, ...) in <out>/<task>/train/, same name. A
finished trial leaves done.json beside ckpt/ (which it removes unless --keep-checkpoints) and a later study
skips it; a killed study started again with the same command resumes every unfinished trial from its
checkpoint (the trainer drops the rows written after it). The trainer writes a trial's rows to
<state>/<task>/<method>_s<seed>/rows/, and the study copies them to <out> after each evaluation once they
reach as far as the rows there (`publish_rows`): a seed trained again from step 0 keeps its earlier curve
in <out> until the new run passes it. By default Ray
runs embedded in this process (nothing to start by hand); --address joins a running cluster, whose machines
need this checkout importable (PYTHONPATH is handed to the workers when set). Methods: the six of Fig. 1
and the two Fig. 2 ablations of DAC, dac_no_kl_reward (use_kl_reward=false) and dac_no_kl_policy
(use_kl_policy_loss=false), which run only on --ablation-tasks (HalfCheetah-v5, as in Fig. 2).

--ensemble N: one trial trains up to N seeds of a (task, method) as one vectorised model (dac_ros/run/ensemble.py;
sac, dac and the two ablations; the other methods stay one seed a trial), with --cpus-per-trial CPUs whatever
its seeds. The groups are consecutive seeds of the plan (`group_trials`; with cheap-first none spans the
third seed of its cell, so every cell still gets three seeds before any gets a fourth: --ensemble 5, seeds
0-4, trains 0-2 then 3-4) and are named for their seeds (Hopper-v5/dac_s0-2). Every seed keeps the files of
a trial of its own: its CSV, its single-seed checkpoint in <state>/<task>/<method>_s<seed>/ckpt/ and its
done.json, so a study with another --ensemble (1 included) and the summary see the same files. The group
is the unit of scheduling, the seed the unit of work: a restarted study forms the same groups, skips the
seeds with done.json and trains the rest of each group together from their checkpoints (seeds whose
checkpoints stand at different steps first catch up to one step: `train_group`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dac_ros.experiments.driver import run_study
from dac_ros.experiments.methods import (  # one record per method
    METHODS,
    MODERN,
    VARIANTS,
)
from dac_ros.experiments.plan import (
    DEFAULT_OUT,
    DEFAULT_STATE,
    PAPER_TASKS,
    SUMMARY_STEPS,
    StudyError,
    group_trials,
    parse_names,
    parse_seeds,
    plan,
    read_marker,
    seed_label,
)
from dac_ros.experiments.report import plot_study, write_summary

# ---- command line ----------------------------------------------------------------------------------------


def _demos_arg(items: list[str]) -> dict[str, str]:
    out = {}
    for item in items:
        task, sep, path = item.partition("=")
        if not sep or not task or not path:
            raise StudyError(f"--demos {item!r}: expected TASK=PATH")
        out[task] = path
    return out


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Every option's default in its help (unless the help states it, or it is an empty list or a flag's False);
    the description and epilog as written."""

    def _get_help_string(self, action):
        if "(default:" in (action.help or "") or action.default in ([], False):
            return action.help
        return super()._get_help_string(action)


SUBCOMMANDS = {
    "summary": "the tables of <out>/README.md (between its markers) from the CSVs, printed",
    "plot": "fig1.png, fig2.png, variants.png and diagnostics.png in <out> from the CSVs",
}
"""dac-study's subcommands beside running the study (no subcommand)."""


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in SUBCOMMANDS:
        cmd = argv.pop(0)
        p = argparse.ArgumentParser(
            prog=f"dac-study {cmd}", description=SUBCOMMANDS[cmd], formatter_class=_HelpFormatter
        )
        p.add_argument("--out", default=DEFAULT_OUT, help="the study's results folder (<out>/<task>/*.csv)")
        p.add_argument("--steps", type=int, default=200_000, help="the budget (summary: complete seeds, AUC end)")
        p.add_argument("--dpi", type=int, default=100, help="plot: resolution of the saved figures")
        p.add_argument(
            "--reference",
            default="dac_plus",
            help="summary: the method of the probability-of-improvement table (dac where the data has none of it)",
        )
        a = p.parse_args(argv)
        from dac_ros.experiments.plots import PlotError

        try:
            if cmd == "plot":
                for path in plot_study(Path(a.out), a.dpi):
                    print(path)
            else:
                at = tuple(s for s in SUMMARY_STEPS if s <= a.steps) or (a.steps,)
                print(write_summary(Path(a.out), a.steps, at, reference=a.reference, dpi=a.dpi))
        except PlotError as e:
            print(f"dac-study {cmd}: {e}", file=sys.stderr)
            return 2
        return 0

    p = argparse.ArgumentParser(
        prog="dac-study",
        usage="dac-study [summary | plot] [options]",
        description=__doc__.split("\n\n")[0],
        formatter_class=_HelpFormatter,
        epilog="subcommands (each with its own --help):\n"
        + "\n".join(f"  dac-study {name:<8} {text}" for name, text in SUBCOMMANDS.items())
        + "\nwithout a subcommand: run (or resume) the study of the options above.",
    )
    p.add_argument("--tasks", default=",".join(PAPER_TASKS), help="comma-separated, or 'all' (the five)")
    p.add_argument(
        "--methods",
        default="all",
        help=f"comma-separated of {', '.join(METHODS)}, or 'all' (all but "
        f"the variants: {', '.join(VARIANTS)}; and {', '.join(MODERN)})",
    )
    p.add_argument("--seeds", default="0-4", metavar="A-B|A,B,..", help="the seeds of every (task, method) cell")
    p.add_argument("--steps", type=int, default=200_000, help="environment steps of each trial (Fig. 1: 200k)")
    p.add_argument("--out", default=DEFAULT_OUT, help="results: <out>/<task>/<method>_s<seed>.csv")
    p.add_argument(
        "--state",
        default=DEFAULT_STATE,
        help="checkpoints (<state>/<task>/<method>_s<seed>/ckpt/), done.json markers, Tune's files",
    )
    p.add_argument("--address", default="", help="join this Ray cluster (default: an embedded local Ray)")
    p.add_argument("--cpus", type=int, default=0, help="CPUs of the embedded Ray (default: all)")
    p.add_argument("--cpus-per-trial", type=float, default=1, help="CPUs each trial gets (and its torch threads)")
    p.add_argument("--gpus-per-trial", default="auto", help="a fraction, or auto (shared by the trials at once)")
    p.add_argument("--max-concurrent", type=int, default=0, help="trials at once (0: as many as fit)")
    p.add_argument(
        "--order",
        default="seed-major",
        choices=("seed-major", "cheap-first"),
        help="seed-major: every cell's seed 0 first, then seed 1, ...; cheap-first: the cheapest "
        "methods first, three seeds a cell before any fourth",
    )
    p.add_argument(
        "--ensemble",
        type=int,
        default=1,
        metavar="N",
        help="up to N seeds of a (task, method) per trial, trained as one model (sac, dac and the "
        "ablations; other methods one seed a trial); 1: one seed a trial",
    )
    p.add_argument("--ablation-tasks", default="HalfCheetah-v5", help="tasks of dac_no_kl_* ('all': every task)")
    p.add_argument(
        "--set",
        nargs="*",
        action="extend",
        default=[],
        metavar="[METHOD:]FIELD=VALUE",
        help="algorithm config overrides, e.g. hidden=[32,32] dac:rnd_epochs=5",
    )
    p.add_argument(
        "--demos",
        nargs="*",
        action="extend",
        default=[],
        metavar="TASK=PATH",
        help="demonstrations of a task (default: the shipped bags of the five tasks)",
    )
    p.add_argument("--reward-delay", type=int, default=10, help="N: the delayed reward window (Section 5.1)")
    p.add_argument("--eval-interval", type=int, default=10_000, help="environment steps between evaluations")
    p.add_argument("--eval-episodes", type=int, default=10, help="episodes per evaluation (Section 5.1)")
    p.add_argument("--checkpoint-interval", type=int, default=10_000, help="environment steps between checkpoints")
    p.add_argument(
        "--train-stats-interval",
        type=int,
        default=5_000,
        help="environment steps per window of the learner's statistics (<out>/<task>/train/)",
    )
    p.add_argument("--retries", type=int, default=1, help="retries of a failed trial (from its checkpoint)")
    p.add_argument("--keep-checkpoints", action="store_true", help="keep the checkpoint of a finished trial")
    p.add_argument("--dry-run", action="store_true", help="print the trials in order and exit")
    p.add_argument("--verbose", type=int, default=0, help="Ray Tune's own reporter (0: only dac-study's lines)")
    a = p.parse_args(argv)
    try:
        tasks = parse_names(a.tasks, PAPER_TASKS, "tasks")
        methods = parse_names(a.methods, [m for m in METHODS if m not in VARIANTS and m not in MODERN], "methods")
        gpus = None if a.gpus_per_trial == "auto" else float(a.gpus_per_trial)
        trials = plan(
            tasks,
            methods,
            parse_seeds(a.seeds),
            a.steps,
            Path(a.out),
            Path(a.state),
            ablation_tasks=parse_names(a.ablation_tasks, ["all"], "ablation-tasks"),
            order=a.order,
            sets=a.set,
            demos=_demos_arg(a.demos),
            reward_delay=a.reward_delay,
            eval_interval=a.eval_interval,
            eval_episodes=a.eval_episodes,
            checkpoint_interval=a.checkpoint_interval,
            train_stats_interval=a.train_stats_interval,
            threads=max(1, int(a.cpus_per_trial)),
            keep_checkpoint=a.keep_checkpoints,
        )
        groups = group_trials(trials, a.ensemble, a.order)
    except (StudyError, ValueError) as e:
        print(f"dac-study: {e}", file=sys.stderr)
        return 2
    if a.dry_run:
        for g in groups:
            done = [t.seed for t in g.trials if read_marker(t)]
            mark = "" if not done else "  (done)" if len(done) == len(g.trials) else f"  (done: s{seed_label(done)})"
            print(f"{g.name}{mark}  {g.trials[0].algo or ''}")
        return 0
    return run_study(
        groups,
        address=a.address,
        cpus=a.cpus or None,
        cpus_per_trial=a.cpus_per_trial,
        gpus_per_trial=gpus,
        max_concurrent=a.max_concurrent or None,
        retries=a.retries,
        state=Path(a.state),
        verbose=a.verbose,
    )


if __name__ == "__main__":
    sys.exit(main())
