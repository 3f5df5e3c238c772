"""Screenshots of the Rerun web viewer in headless Chromium, standard library only: a tool of
tests/test_viz_web.py and scripts/screenshot_viewer.py, not part of the library.

Chromium's `--screenshot` flag cannot be used: its `--virtual-time-budget` runs out in virtual time while
the viewer's WebAssembly still compiles in real time, so it captures "Loading Application Bundle...".
Instead Chromium is driven over the DevTools protocol on a pipe (`--remote-debugging-pipe`: JSON
messages, NUL-terminated, on fds 3 and 4): open the page, wait real seconds, Page.captureScreenshot.

WebGL without a GPU: `--disable-gpu` plus `--enable-unsafe-swiftshader` (SwiftShader, the software
renderer); the viewer then shows "Software rasterizer" in its top bar.

Debian packages: chromium (apt-get install -y chromium).
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",
    "--hide-scrollbars",
    "--mute-audio",
)


class BrowserError(RuntimeError):
    pass


def find_chromium() -> str | None:
    """Path of a Chromium/Chrome executable ($CHROMIUM first), or None."""
    env = os.environ.get("CHROMIUM")
    if env and shutil.which(env):
        return shutil.which(env)
    for name in CHROMIUM_NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


class _Pipe:
    def __init__(self, proc: subprocess.Popen, write_fd: int, read_fd: int):
        self.proc, self.w, self.r = proc, write_fd, read_fd
        self.buf, self.next_id = b"", 0
        self.events: list[dict] = []

    def call(self, method: str, params: dict | None = None, session: str | None = None, timeout: float = 30.0) -> dict:
        self.next_id += 1
        msg: dict = {"id": self.next_id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self.w, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while True:
            while b"\0" in self.buf:
                raw, self.buf = self.buf.split(b"\0", 1)
                reply = json.loads(raw)
                if reply.get("id") == self.next_id:
                    if "error" in reply:
                        raise BrowserError(f"{method}: {reply['error']}")
                    return reply.get("result", {})
                self.events.append(reply)
            if time.monotonic() > deadline:
                raise BrowserError(f"{method}: no reply from chromium in {timeout:.0f} s")
            import select

            ready, _, _ = select.select([self.r], [], [], 0.5)
            if ready:
                chunk = os.read(self.r, 1 << 20)
                if not chunk:
                    raise BrowserError(f"{method}: chromium exited (rc={self.proc.poll()})")
                self.buf += chunk


def screenshot(
    url: str,
    out: str | os.PathLike,
    *,
    wait_s: float = 60.0,
    min_wait_s: float = 5.0,
    interval_s: float = 2.0,
    min_colors: int = 1000,
    width: int = 1600,
    height: int = 900,
    chromium: str | None = None,
    extra_flags: tuple[str, ...] = (),
    log: str | os.PathLike | None = None,
) -> dict:
    """Open `url` in headless Chromium and save a `width` x `height` PNG of it to `out` once the page has
    settled: after `min_wait_s`, a capture every `interval_s` until two consecutive ones are the same and
    show at least `min_colors` distinct colours (the viewer's loading screen has a few hundred), at most
    `wait_s` seconds (then the last capture is kept). Returns png_stats of it plus 'settled', 'seconds'."""
    exe = chromium or find_chromium()
    if exe is None:
        raise BrowserError("chromium not found: apt-get install -y chromium (or set $CHROMIUM)")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    profile = tempfile.mkdtemp(prefix="dac-chromium-")
    to_child_r, to_child_w = os.pipe()
    from_child_r, from_child_w = os.pipe()

    def child_fds():  # fd 3: chromium reads commands, fd 4: chromium writes replies
        a, b = os.dup(to_child_r), os.dup(from_child_w)
        os.dup2(a, 3)
        os.dup2(b, 4)

    args = [
        exe,
        *CHROMIUM_FLAGS,
        *extra_flags,
        f"--user-data-dir={profile}",
        f"--window-size={width},{height}",
        "--remote-debugging-pipe",
        "about:blank",
    ]
    err = open(log, "w") if log else subprocess.DEVNULL  # noqa: SIM115 - closed below
    proc = subprocess.Popen(
        args, preexec_fn=child_fds, close_fds=False, stdin=subprocess.DEVNULL, stdout=err, stderr=err
    )
    os.close(to_child_r)
    os.close(from_child_w)
    pipe = _Pipe(proc, to_child_w, from_child_r)
    try:
        targets = pipe.call("Target.getTargets")["targetInfos"]
        page = next(t for t in targets if t["type"] == "page")
        session = pipe.call("Target.attachToTarget", {"targetId": page["targetId"], "flatten": True})["sessionId"]
        pipe.call(
            "Emulation.setDeviceMetricsOverride",
            {"width": width, "height": height, "deviceScaleFactor": 1, "mobile": False},
            session,
        )
        pipe.call("Page.enable", session=session)
        t0 = time.monotonic()
        pipe.call("Page.navigate", {"url": url}, session)
        time.sleep(min_wait_s)
        previous, settled = None, False
        while True:
            png = base64.b64decode(
                pipe.call("Page.captureScreenshot", {"format": "png"}, session, timeout=60.0)["data"]
            )
            out.write_bytes(png)
            if os.environ.get("DAC_BROWSER_DEBUG"):
                print(
                    f"  capture at {time.monotonic() - t0:.1f} s: {png_stats(out)}, same as previous: "
                    f"{previous is not None and _same_image(previous, png)}",
                    flush=True,
                )
            if previous is not None and _same_image(previous, png) and png_stats(out)["colors"] >= min_colors:
                settled = True
                break
            if time.monotonic() - t0 + interval_s > wait_s:
                break
            previous = png
            time.sleep(interval_s)
        seconds = time.monotonic() - t0
        try:
            pipe.call("Browser.close", timeout=5.0)
        except BrowserError:
            pass
    finally:
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
        os.close(to_child_w)
        os.close(from_child_r)
        if log:
            err.close()
        shutil.rmtree(profile, ignore_errors=True)
    return {**png_stats(out), "settled": settled, "seconds": round(seconds, 1)}


def _same_image(a: bytes, b: bytes, tolerance: float = 0.002) -> bool:
    """Whether two PNGs differ in at most `tolerance` of their pixels (a blinking cursor, a latency label)."""
    import io

    import numpy as np
    from PIL import Image

    x = np.asarray(Image.open(io.BytesIO(a)).convert("RGB"))
    y = np.asarray(Image.open(io.BytesIO(b)).convert("RGB"))
    if x.shape != y.shape:
        return False
    return float((x != y).any(axis=2).mean()) <= tolerance


def png_stats(path: str | os.PathLike) -> dict:
    """Size, number of distinct colours and share of the most common colour of a PNG (blank-page check)."""
    import numpy as np
    from PIL import Image

    img = np.asarray(Image.open(path).convert("RGB"))
    flat = img.reshape(-1, 3)
    packed = (flat[:, 0].astype(np.uint32) << 16) | (flat[:, 1].astype(np.uint32) << 8) | flat[:, 2]
    _, counts = np.unique(packed, return_counts=True)
    return {
        "width": int(img.shape[1]),
        "height": int(img.shape[0]),
        "colors": int(len(counts)),
        "dominant_share": float(counts.max() / counts.sum()),
    }
