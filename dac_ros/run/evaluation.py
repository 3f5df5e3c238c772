"""The evaluation protocol of Section 5.1: the deterministic policy, `eval_episodes` (10) episodes every
`eval_interval` (10k) environment steps on a separate environment instance, reporting the true
(undelayed) return. Results are rows of CSV/JSON with task, algorithm, seed, step, returns and commit."""

from __future__ import annotations

import csv
import json
import os
import subprocess
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from dac_ros.files import atomic_write

CSV_FIELDS = [
    "task",
    "algorithm",
    "seed",
    "env_step",
    "policy_version",
    "mean_return",
    "std_return",
    "returns",
    "commit",
    "machine",
    "precision",
]
"""`machine` (CPU model and vector/matrix extensions: a row's bits reproduce only on the same kind of CPU) and
`precision` (the learner's fp32 or bf16) were added on 2026-12-24; rows written before are blank there."""


def machine_label() -> str:
    """The machine a result was computed on, for its row: 'CPU model | extensions | N cores' (machine.machine_record),
    with ' | MKL isa' under DAC_MKL_DISPATCH=isa and the CUDA device where one is used."""
    from dac_ros.machine import machine_record

    m = machine_record()
    label = f"{m['cpu']} | {' '.join(m['isa']) or 'no listed extensions'} | {m['cores']} cores"
    if m["mkl_dispatch"] != "vendor":  # DAC_MKL_DISPATCH=isa: other float32 kernels (dac_ros/mkl.py)
        label += f" | MKL {m['mkl_dispatch']}"
    try:
        import torch

        if torch.cuda.is_available():
            label += f" | {torch.cuda.get_device_name(0)}"
    except Exception:  # noqa: BLE001 - no CUDA runtime: the CPU label alone
        pass
    return label


def current_commit() -> str:
    """The checkout's commit (with '-dirty' when it has changes), or 'unknown'."""
    root = Path(__file__).resolve().parents[2]
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "--short=12", "HEAD"], cwd=root, capture_output=True, text=True, timeout=5
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
            timeout=5,
        ).stdout.strip()
        return (sha + ("-dirty" if dirty else "")) if sha else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


@dataclass
class EpisodeRecord:
    actor_id: str
    episode_id: int
    env_step: int
    evaluation: bool
    policy_version: int
    true_return: float
    delayed_return: float
    length: int


@dataclass
class EvaluationRecord:
    task: str
    algorithm: str
    seed: int
    env_step: int
    policy_version: int
    returns: list[float] = field(default_factory=list)
    commit: str = ""
    machine: str = ""
    """machine_label() of the learner that wrote the row ('' in rows written before the column)."""
    precision: str = ""
    """The learner's AlgoConfig.precision (fp32 / bf16; '' in rows written before the column)."""

    @property
    def mean_return(self) -> float:
        return float(np.mean(self.returns)) if self.returns else float("nan")

    @property
    def std_return(self) -> float:
        return float(np.std(self.returns)) if self.returns else float("nan")

    def row(self) -> dict:
        d = asdict(self)
        d.update(mean_return=self.mean_return, std_return=self.std_return, returns=json.dumps(self.returns))
        return {k: d[k] for k in CSV_FIELDS}

    @classmethod
    def from_row(cls, r: dict) -> EvaluationRecord:
        """The record of one `row()` (as read back from a checkpoint or the results CSV)."""
        return cls(
            r["task"],
            r["algorithm"],
            int(r["seed"]),
            int(r["env_step"]),
            int(r["policy_version"]),
            json.loads(r["returns"]),
            r.get("commit", ""),
            r.get("machine") or "",
            r.get("precision") or "",
        )


def append_csv(path: str | os.PathLike, record: EvaluationRecord) -> None:
    """Append one evaluation row (header written when the file is new; a file whose header lacks columns of
    CSV_FIELDS, written before they existed, is first rewritten with them, its rows blank there)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    new = not path.exists() or path.stat().st_size == 0
    if not new:
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            fields = reader.fieldnames or []
            rows = list(reader) if set(CSV_FIELDS) - set(fields) else None
        if rows is not None:
            with atomic_write(path, newline="") as f:
                w = csv.DictWriter(f, fieldnames=[*CSV_FIELDS, *(c for c in fields if c not in CSV_FIELDS)])
                w.writeheader()
                w.writerows(rows)
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_FIELDS)
        if new:
            w.writeheader()
        w.writerow(record.row())


def drop_rows_after(path: str | os.PathLike, task: str, algorithm: str, seed: int, env_step: int) -> int:
    """Remove one run's rows past `env_step` from a results CSV; the number removed. A run resumed from a
    checkpoint at that point writes those evaluations again, so the rows its killed predecessor wrote after
    the checkpoint would otherwise stand twice. Other runs' rows and the order stay; the file is replaced
    atomically."""
    path = Path(path)
    if not path.exists() or path.stat().st_size == 0:
        return 0
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        fields = reader.fieldnames or CSV_FIELDS
        rows = list(reader)

    def later(r: dict) -> bool:
        try:
            same_run = (r["task"], r["algorithm"], int(r["seed"])) == (task, algorithm, seed)
            return same_run and int(r["env_step"]) > env_step
        except (KeyError, TypeError, ValueError):
            return False  # not a row of this run as far as can be told: kept

    kept = [r for r in rows if not later(r)]
    if len(kept) == len(rows):
        return 0
    with atomic_write(path, newline="") as tmp:
        w = csv.DictWriter(tmp, fieldnames=fields)
        w.writeheader()
        w.writerows(kept)
    return len(rows) - len(kept)


def read_csv(path: str | os.PathLike) -> list[EvaluationRecord]:
    out = []
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            out.append(EvaluationRecord.from_row(r))
    return out


def read_run_rows(path: str | os.PathLike, task: str, algorithm: str, seed: int) -> list[EvaluationRecord]:
    """One run's rows of a results CSV, in file order (none for a missing or empty file; rows that do not
    parse, or of other runs, are skipped)."""
    path = Path(path)
    if not path.exists() or path.stat().st_size == 0:
        return []
    out = []
    with path.open(newline="") as f:
        for r in csv.DictReader(f):
            try:
                if (r["task"], r["algorithm"], int(r["seed"])) == (task, algorithm, seed):
                    out.append(EvaluationRecord.from_row(r))
            except (KeyError, TypeError, ValueError):
                continue
    return out


def restore_rows(path: str | os.PathLike, records: list[EvaluationRecord]) -> int:
    """Write back the rows of `records` (one run's evaluations, as its checkpoint holds them) that a results
    CSV lacks, for instance a file lost with a work tree while the checkpoint survived; the number written.
    The run's rows end up in step order after the other runs' rows; the file is replaced atomically."""
    if not records:
        return 0
    path = Path(path)
    run = (records[0].task, records[0].algorithm, records[0].seed)
    rows: list[dict] = []
    if path.exists() and path.stat().st_size > 0:
        with path.open(newline="") as f:
            rows = list(csv.DictReader(f))

    def of_run(r: dict) -> bool:
        try:
            return (r["task"], r["algorithm"], int(r["seed"])) == run
        except (KeyError, TypeError, ValueError):
            return False

    present = {int(r["env_step"]) for r in rows if of_run(r)}
    missing = [e for e in records if e.env_step not in present]
    if not missing:
        return 0
    mine = sorted([r for r in rows if of_run(r)] + [e.row() for e in missing], key=lambda r: int(r["env_step"]))
    with atomic_write(path, newline="") as tmp:
        w = csv.DictWriter(tmp, fieldnames=CSV_FIELDS)
        w.writeheader()
        w.writerows([r for r in rows if not of_run(r)] + mine)
    return len(missing)


def evaluation_due(env_step: int, total_steps: int, eval_interval: int, eval_episodes: int) -> bool:
    """Whether an evaluation round (Section 5.1) starts right after training step `env_step`: every
    `eval_interval` steps and after the last one. The one rule of the sim and of the learning side."""
    return eval_episodes > 0 and ((eval_interval > 0 and env_step % eval_interval == 0) or env_step == total_steps)
