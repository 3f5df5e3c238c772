"""The `serve` sink end to end: a short training run served with the web viewer, opened in headless
Chromium (Debian package `chromium`), screenshot checked for drawn plots and robot.

Without chromium this test FAILS with instructions, unless DAC_SKIP_BROWSER=1 is set explicitly (then it
is reported as skipped). The screenshot is kept at $DAC_ARTIFACTS/viz_web.png when that is set."""

from __future__ import annotations

import os
import shutil
import socket
import sys
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import torch

from dac_ros.config import RunConfig
from dac_ros.run.trainer import InProcessTrainer
from dac_ros.viz import RunLogger

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "scripts"))
from viz_browser import find_chromium, screenshot  # noqa: E402 - a script-side tool, not the library

pytestmark = pytest.mark.slow


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def chromium():
    exe = find_chromium()
    if exe is None:
        if os.environ.get("DAC_SKIP_BROWSER") == "1":
            pytest.skip("DAC_SKIP_BROWSER=1: chromium not installed, web viewer test skipped on request")
        pytest.fail(
            "chromium not found: install it (apt-get install -y chromium) or set DAC_SKIP_BROWSER=1 to skip "
            "the web viewer test explicitly"
        )
    return exe


def _pixels_near(img: np.ndarray, rgb, tol: int = 40) -> int:
    return int((np.abs(img.astype(int) - np.array(rgb)).sum(axis=2) < tol).sum())


def test_served_run_in_headless_chromium(chromium, tmp_path):
    from PIL import Image

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    grpc_port, web_port = _free_port(), _free_port()
    logger = RunLogger(
        "web-test",
        "trainer",
        sink="serve",
        grpc_port=grpc_port,
        web_port=web_port,
        bind="127.0.0.1",
        learner_every=20,
        robot_train_every=2,
        quiet=True,
    )
    joined = None
    try:
        assert logger.web_url == (
            f"http://localhost:{web_port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc_port}%2Fproxy"
        )
        assert f"rerun --connect rerun+http://{socket.gethostname()}:{grpc_port}/proxy" in logger.messages[0]
        html = urllib.request.urlopen(logger.web_url, timeout=10).read().decode()
        assert "rerun" in html.lower()

        run = RunConfig(
            task="InvertedPendulum-v5",
            algorithm="sac",
            total_steps=400,
            eval_interval=400,
            eval_episodes=2,
            algo={"warmup_steps": 200, "hidden": (32, 32), "batch_size": 64},
        )
        trainer = InProcessTrainer(run, hooks=[logger])
        trainer.train()
        trainer.close()
        # a second node of the same run joins the server instead of starting its own
        joined = RunLogger("web-test", "actor0", sink="serve", grpc_port=grpc_port, web_port=web_port, quiet=True)
        assert joined.web_url is None and joined.grpc_url == logger.grpc_url
        joined.log_text("actor0 connected", env_step=400)
        joined.flush()
        logger.flush()

        png = tmp_path / "viz_web.png"
        stats = screenshot(logger.web_url, png, wait_s=150, log=tmp_path / "chromium.log")
    finally:
        torch.set_num_threads(threads)
        if joined is not None:
            joined.close()
        logger.close()
    if os.environ.get("DAC_ARTIFACTS"):
        Path(os.environ["DAC_ARTIFACTS"]).mkdir(parents=True, exist_ok=True)
        shutil.copy(png, Path(os.environ["DAC_ARTIFACTS"]) / "viz_web.png")
    print(f"\nweb viewer screenshot: {png} {stats}")

    assert (stats["width"], stats["height"]) == (1600, 900)
    # the loading screen and an empty layout have well under 1000 colours and one dominant colour
    assert stats["colors"] > 1500 and stats["dominant_share"] < 0.95, stats
    img = np.asarray(Image.open(png).convert("RGB"))
    assert _pixels_near(img, (255, 127, 14)) > 200, "no delayed-reward series (orange) drawn"
    cart = (
        (img[..., 0] > 100)
        & (img[..., 1] > 100)
        & (img[..., 2] < 60)
        & (np.abs(img[..., 0].astype(int) - img[..., 1]) < 30)
    )
    assert cart[:, 1000:].sum() > 100, "no robot (yellow cart) in the 3D view"
