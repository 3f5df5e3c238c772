#!/usr/bin/env python
"""Screenshot of the Rerun web viewer showing a real short run (default: DAC on Hopper-v5), for the docs.

    python scripts/screenshot_viewer.py                      # trains ~3k steps, writes docs/rerun_screenshot.png
    python scripts/screenshot_viewer.py --demos bags/hopper  # with real demonstrations
    python scripts/screenshot_viewer.py --from-rrd runs/<id>/rerun   # an existing run's part files

Live mode trains in this process with the `serve+rrd` sink (gRPC server + web viewer on free localhost
ports), then opens the viewer in headless Chromium (scripts/viz_browser.py) and saves the PNG once the page
has settled. --from-rrd serves the part files with `rerun --serve-web` instead, which also checks that
`rerun runs/<id>/rerun/*.rrd` shows the parts as one recording. Without --demos, DAC gets a few
random-policy trajectories as 'demonstrations': enough to draw every panel, not a result. Ends with one
JSON line (path, size, colours, seconds).
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def random_demos(task: str, path: Path, episodes: int = 10, seed: int = 0) -> Path:
    """A placeholder demonstration set: `episodes` random-policy trajectories of `task`, as .npz."""
    import numpy as np

    from dac_ros.envs import make_env
    from dac_ros.run.demos import save_npz
    from dac_ros.types import Demonstrations

    env, rng = make_env(task, 1), np.random.default_rng(seed)
    cols: dict[str, list] = {k: [] for k in ("obs", "actions", "next_obs", "rewards", "dones", "episode_ids")}
    returns = {}
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        done, total = False, 0.0
        while not done:
            a = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
            nxt, r, term, trunc, _ = env.step(a)
            for k, v in zip(cols, (obs, a, nxt, r, term, ep)):
                cols[k].append(v)
            obs, done, total = nxt, term or trunc, total + float(r)
        returns[ep] = total
    save_npz(path, Demonstrations(**{k: np.asarray(v) for k, v in cols.items()}, returns=returns))
    return path


def live(args) -> tuple[str, object, dict]:
    import torch

    from dac_ros.config import RunConfig
    from dac_ros.run.trainer import InProcessTrainer
    from dac_ros.viz import RunLogger, new_run_id

    torch.set_num_threads(args.threads)
    demos = args.demos
    if args.algorithm == "dac" and not demos:
        demos = str(random_demos(args.task, Path(tempfile.mkdtemp()) / "random_demos.npz"))
    algo = {"warmup_steps": args.warmup, "hidden": (args.hidden, args.hidden), "batch_size": 64}
    if args.algorithm == "dac":
        algo.update(disc_hidden=(args.hidden, args.hidden), rnd_hidden=(args.hidden, args.hidden), rnd_epochs=20)
    run = RunConfig(
        task=args.task,
        algorithm=args.algorithm,
        seed=args.seed,
        total_steps=args.steps,
        eval_interval=args.eval_interval,
        eval_episodes=args.eval_episodes,
        demos=demos or "",
        algo=algo,
    )
    run_id = new_run_id()
    logger = RunLogger(
        run_id,
        "trainer",
        sink="serve+rrd",
        out_dir=args.out_dir,
        grpc_port=free_port(),
        web_port=free_port(),
        bind="127.0.0.1",
        learner_every=args.learner_every,
        robot_train_every=args.robot_train_every,
    )
    trainer = InProcessTrainer(run, hooks=[logger], progress=True)
    t0 = time.perf_counter()
    trainer.train()
    train_s = time.perf_counter() - t0
    trainer.close()  # the logger's on_close hook flushes it; the viewer keeps serving until logger.close()
    info = {
        "run_id": run_id,
        "train_s": round(train_s, 1),
        "updates": trainer.core.update_steps,
        "evaluations": [round(e.mean_return, 1) for e in trainer.evaluations],
        "rrd": str(logger.rrd_path),
    }
    return logger.web_url, logger, info


def from_rrd(args) -> tuple[str, object, dict]:
    from dac_ros.viz import grpc_url, web_viewer_url

    parts = sorted(Path(args.from_rrd).glob("*.rrd"))
    if not parts:
        raise SystemExit(f"{args.from_rrd}: no .rrd files")
    gp, wp = free_port(), free_port()
    rerun = Path(sys.executable).with_name("rerun")
    proc = subprocess.Popen(
        [
            str(rerun),
            "--serve-web",
            "--bind",
            "127.0.0.1",
            "--port",
            str(gp),
            "--web-viewer-port",
            str(wp),
            *map(str, parts),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", wp)) == 0:
                break
        time.sleep(0.3)
    return web_viewer_url("127.0.0.1", wp, grpc_url("127.0.0.1", gp)), proc, {"parts": [str(p) for p in parts]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="Hopper-v5")
    p.add_argument("--algorithm", default="dac")
    p.add_argument("--demos", default="")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--warmup", type=int, default=1000)
    p.add_argument("--eval-interval", type=int, default=1000)
    p.add_argument("--eval-episodes", type=int, default=2)
    p.add_argument("--hidden", type=int, default=64)
    p.add_argument("--learner-every", type=int, default=50)
    p.add_argument("--robot-train-every", type=int, default=10)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out-dir", default=str(Path(tempfile.gettempdir()) / "dac_ros_screenshot_runs"))
    p.add_argument("--from-rrd", default="", help="directory of .rrd part files to show instead of training")
    p.add_argument("--wait", type=float, default=120.0, help="at most this many seconds for the page to settle")
    p.add_argument("-o", "--output", default=str(ROOT / "docs" / "rerun_screenshot.png"))
    args = p.parse_args(argv)

    from viz_browser import screenshot  # beside this script

    url, owner, info = from_rrd(args) if args.from_rrd else live(args)
    print(f"screenshot of {url}", file=sys.stderr)
    try:
        stats = screenshot(url, args.output, wait_s=args.wait, log=Path(args.output).with_suffix(".chromium.log"))
    finally:
        if isinstance(owner, subprocess.Popen):
            owner.send_signal(signal.SIGINT)  # the rerun CLI stops on SIGINT (it ignores SIGTERM)
            try:
                owner.wait(timeout=10)
            except subprocess.TimeoutExpired:
                owner.kill()
        else:
            owner.close()
    Path(args.output).with_suffix(".chromium.log").unlink(missing_ok=True)
    print(json.dumps({"png": args.output, **stats, **info}))
    return 0 if stats["colors"] >= 1000 else 1


if __name__ == "__main__":
    sys.exit(main())
