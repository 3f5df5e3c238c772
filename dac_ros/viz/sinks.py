"""Where a run's recording goes: the sink names, run ids and part files, and opening a RecordingStream on
its sinks (an .rrd file, a hosted gRPC server with the web viewer, the native viewer, a remote server)."""

from __future__ import annotations

import os
import socket
import sys
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import quote

import rerun as rr

APPLICATION_ID = "dac_ros"
SINKS = ("rrd", "serve", "viewer", "connect", "none")
DEFAULT_GRPC_PORT = 9876
DEFAULT_WEB_PORT = 9090
NODE_ROOTS = ("learner", "sim", "actor", "evaluation", "bag")


def new_run_id() -> str:
    """A fresh run id: UTC time plus 6 random hex digits, e.g. 20261213-083512-1a2b3c."""
    return time.strftime("%Y%m%d-%H%M%S", time.gmtime()) + "-" + uuid.uuid4().hex[:6]


def next_part(folder: Path, node: str) -> Path:
    """<node>.rrd, or <node>.1.rrd, <node>.2.rrd, ... when a resumed run finds earlier parts: nothing a
    previous launch wrote is overwritten, and `rerun <folder>/*.rrd` still opens every part as one run."""
    path, k = folder / f"{node}.rrd", 0
    while path.exists():
        k += 1
        path = folder / f"{node}.{k}.rrd"
    return path


def parse_sink(sink: str) -> tuple[str, bool]:
    """'serve+rrd' -> ('serve', True); 'rrd' -> ('rrd', True); 'none' -> ('none', False)."""
    parts = [p.strip().lower() for p in str(sink).replace(",", "+").split("+") if p.strip()]
    if not parts or any(p not in SINKS for p in parts) or len(set(parts)) != len(parts):
        raise ValueError(f"rerun sink {sink!r}: expected one of {', '.join(SINKS)} (or 'serve+rrd', 'viewer+rrd')")
    live = [p for p in parts if p not in ("rrd", "none")]
    if len(live) > 1 or ("none" in parts and len(parts) > 1):
        raise ValueError(f"rerun sink {sink!r}: at most one of serve/viewer/connect, plus optionally rrd")
    if "none" in parts:
        return "none", False
    return (live[0] if live else "rrd"), "rrd" in parts


def has_display() -> bool:
    """Whether a native viewer window can open here."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _port_in_use(port: int, host: str = "127.0.0.1") -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.2)
        return s.connect_ex((host, port)) == 0


def grpc_url(host: str, port: int) -> str:
    """The 0.41 gRPC proxy URL: rerun+http://HOST:PORT/proxy."""
    return f"rerun+http://{host}:{port}/proxy"


def web_viewer_url(web_host: str, web_port: int, grpc: str) -> str:
    """The URL that opens the served web viewer connected to the gRPC server `grpc`."""
    return f"http://{web_host}:{web_port}/?url={quote(grpc, safe='')}"


def open_command(rrd_path: Path | None, grpc_port: int) -> str:
    """The line that opens every part file of a run: rerun runs/<run_id>/rerun/*.rrd."""
    if rrd_path is None:
        return f"rerun {grpc_url('127.0.0.1', grpc_port)}"
    return f"rerun {rrd_path.parent}/*.rrd"


@dataclass
class OpenedRecording:
    """A RecordingStream on its sinks, and where it sends."""

    rec: rr.RecordingStream
    mode: str  # the live sink after fallbacks ('viewer' without a display becomes 'rrd')
    save_rrd: bool
    flush_s: float
    rrd_path: Path | None = None
    grpc_url: str | None = None
    web_url: str | None = None


def open_recording(
    run_id: str,
    node: str,
    mode: str,
    save_rrd: bool,
    *,
    path: str | os.PathLike | None,
    out_dir: str | os.PathLike,
    flush_s: float | None,
    grpc_port: int,
    web_port: int,
    bind: str,
    connect: str | None,
    say: Callable[[str], None],
) -> OpenedRecording:
    """Open run `run_id`'s recording for `node` on the sinks of `parse_sink`'s (mode, save_rrd); `say`
    reports where the data goes."""
    if mode == "viewer" and not has_display():
        say(
            "rerun: no display for the native viewer (DISPLAY/WAYLAND_DISPLAY unset); writing an .rrd "
            "instead (rerun:=serve watches from another machine)"
        )
        mode, save_rrd = "rrd", True
    # An .rrd alone needs no low latency: fewer, larger chunks (5 s instead of 200 ms) keep the file small.
    flush_s = float(flush_s if flush_s is not None else (5.0 if mode == "rrd" else 1.0))
    batcher = rr.ChunkBatcherConfig(flush_tick=max(flush_s, 0.2)) if mode == "rrd" else None
    out = OpenedRecording(
        rr.RecordingStream(APPLICATION_ID, recording_id=run_id, batcher_config=batcher), mode, save_rrd, flush_s
    )
    sinks: list[Any] = []
    if save_rrd or mode == "rrd":
        out.rrd_path = Path(path) if path else next_part(Path(out_dir) / run_id / "rerun", node)
        out.rrd_path.parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(out.rrd_path)))
    if mode == "serve":
        sinks.append(_serve_sink(out, run_id, node, grpc_port, web_port, bind, say))
    elif mode == "viewer":
        out.grpc_url = grpc_url("127.0.0.1", grpc_port)
        if not _port_in_use(grpc_port):
            out.rec.spawn(port=grpc_port, connect=False)  # another node may have started it
        sinks.append(rr.GrpcSink(out.grpc_url))
    elif mode == "connect":
        out.grpc_url = connect or grpc_url("127.0.0.1", grpc_port)
        sinks.append(rr.GrpcSink(out.grpc_url))
    out.rec.set_sinks(*sinks)
    if out.rrd_path is not None:
        say(f"rerun: {node} writes {out.rrd_path}; open the run with: {open_command(out.rrd_path, grpc_port)}")
    return out


def _serve_sink(
    out: OpenedRecording, run_id: str, node: str, grpc_port: int, web_port: int, bind: str, say: Callable[[str], None]
):
    """Host the gRPC server and the web viewer, or join the run's server when a node already hosts it."""
    local = grpc_url("127.0.0.1", grpc_port)
    out.grpc_url = local
    if _port_in_use(grpc_port):
        say(f"rerun: {node} joins the run's Rerun server at {local}")
        return rr.GrpcSink(local)
    sink = rr.GrpcServerSink(
        bind_ip=bind, port=grpc_port, cors_allow_origin=[f"http://*:{web_port}", f"https://*:{web_port}"]
    )
    rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=local)
    out.web_url = web_viewer_url("localhost", web_port, local)
    host = socket.gethostname()
    remote = grpc_url(host, grpc_port)
    say(
        f"rerun: serving run {run_id}\n"
        f"  web viewer (this machine):   {out.web_url}\n"
        f"  web viewer (other machines): {web_viewer_url(host, web_port, remote)}\n"
        f"  native viewer:               rerun --connect {remote}"
        + ("" if bind != "127.0.0.1" else "  (bound to 127.0.0.1: use an SSH tunnel)")
    )
    return sink
