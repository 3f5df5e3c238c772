"""The launcher on one host: each run claims its own ROS domain and output folder (two launchers started at
once never share either; a clash with a given domain or run id is refused, naming the run that holds it),
the exit code and report say what the nodes logged (FATAL or a traceback is a failure even after exit 0),
and the discovery range and static peers reach the nodes. The nodes here are a fake executable (the
launcher's `executable()` is replaced), so no DDS is involved."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from dac_ros.ros import launch

STAMP = "20250101-000000"
FAKE_NODE = textwrap.dedent("""\
    #!{python}
    # A stand-in for learner_node/actor_node/sim_node: records its environment and arguments in
    # <output>/fake_<node>.json, then behaves as $FAKE_MODE says (for the nodes named in $FAKE_NODES, all if unset).
    import json, os, pathlib, signal, sys, time
    args = sys.argv[1:]
    node = next(a.split(":=", 1)[1] for a in args if a.startswith("__node:="))
    results = next(a.split(":=", 1)[1] for a in args if a.startswith("results:="))
    env = {{k: os.environ.get(k) for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS",
                                         "ROS_LOCALHOST_ONLY")}}
    mode = os.environ.get("FAKE_MODE", "ok")
    if os.environ.get("FAKE_NODES") and node not in os.environ["FAKE_NODES"].split(","):
        mode = "ok"
    interrupted = []
    signal.signal(signal.SIGINT, lambda *a: interrupted.append(1))
    out = pathlib.Path(results).parent
    tmp = out / f".fake_{{node}}.json.tmp"  # written whole, then renamed: a reader never sees half a file
    tmp.write_text(json.dumps({{"env": env, "args": args, "pid": os.getpid()}}))
    os.replace(tmp, out / f"fake_{{node}}.json")
    print(f"[INFO] [0.0] [{{node}}]: up", flush=True)
    if mode == "fatal":
        print(f"[FATAL] [0.1] [{{node}}]: Exception in 'subscriptions' callback", flush=True)
        print("Traceback (most recent call last):", flush=True)
        print(f"[ERROR] [0.2] [{{node}}]: something else", flush=True)
    elif mode.startswith("exit"):
        sys.exit(int(mode[4:]))
    elif mode in ("wait", "wait_traceback"):  # until the release file exists or SIGINT
        release = pathlib.Path(os.environ["FAKE_RELEASE"])
        while not release.exists() and not interrupted:
            time.sleep(0.05)
        if interrupted and mode == "wait_traceback":
            print("Traceback (most recent call last):\\nKeyboardInterrupt", flush=True)
    sys.exit(0)
    """)
LAUNCHER = (
    "import sys; from dac_ros.ros import launch; "
    "launch.executable = lambda name: {fake!r}; launch.timestamp = lambda: {stamp!r}; "
    "sys.exit(launch.main(sys.argv[1:]))"
)


@pytest.fixture
def host(tmp_path, monkeypatch):
    """A working folder with the fake node, and an environment of this host's own domain lock folder."""
    fake = tmp_path / "fake_node"
    fake.write_text(FAKE_NODE.format(python=sys.executable))
    fake.chmod(0o755)
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS", "FAKE_MODE")
    }
    env.update({launch.DOMAIN_LOCKS_ENV: str(tmp_path / "locks"), "FAKE_RELEASE": str(tmp_path / "release")})
    for name in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv(launch.DOMAIN_LOCKS_ENV, str(tmp_path / "locks"))
    return {"dir": tmp_path, "fake": fake, "env": env}


def start(host, *args: str, **env: str) -> subprocess.Popen:
    code = LAUNCHER.format(fake=str(host["fake"]), stamp=STAMP)
    return subprocess.Popen(
        [sys.executable, "-c", code, "task:=InvertedPendulum-v5", "progress:=0", "grace:=30", *args],
        cwd=host["dir"],
        env={**host["env"], **env},
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def run(host, *args: str, **env: str) -> tuple[int, str]:
    proc = start(host, *args, **env)
    out, _ = proc.communicate(timeout=300)
    return proc.returncode, out


def wait_for(paths: list[Path], procs: list[subprocess.Popen]) -> None:
    """Until every path exists (the fakes are up); fails if a launcher ended first."""
    deadline = time.monotonic() + 300  # a bound for a broken run only; nothing here is timed
    while not all(p.exists() for p in paths):
        for proc in procs:
            if proc.poll() is not None:
                pytest.fail(f"launcher ended early with {proc.returncode}:\n{proc.stdout.read()}")
        assert time.monotonic() < deadline, f"never appeared: {[p for p in paths if not p.exists()]}"
        time.sleep(0.05)


def test_two_launches_at_once_get_their_own_domain_and_folder_and_clashes_are_refused(host):
    """Same inputs, same second (the clock is fixed): the second gets <run_id>-2 and the next free domain.
    While both run, a launch asking for the first's domain, or for its run id, is refused, naming it."""
    base = f"InvertedPendulum-v5_dac_s0_{STAMP}"
    runs = host["dir"] / "runs"
    first = start(host, "nodes:=learner", FAKE_MODE="wait")
    wait_for([runs / base / "fake_learner.json"], [first])
    second = start(host, "nodes:=learner", FAKE_MODE="wait")
    try:
        wait_for([runs / f"{base}-2" / "fake_learner.json"], [first, second])
        info = [json.loads((runs / r / "launch.json").read_text()) for r in (base, f"{base}-2")]
        assert [i["run_id"] for i in info] == [base, f"{base}-2"]
        assert info[0]["domain_id"] == launch.default_domain(base)  # the derived one, free here
        assert info[1]["domain_id"] != info[0]["domain_id"]
        for run_id, i in zip((base, f"{base}-2"), info):
            seen = json.loads((runs / run_id / "fake_learner.json").read_text())
            assert seen["env"]["ROS_DOMAIN_ID"] == str(i["domain_id"])
            assert f"run_id:={run_id}" in seen["args"] and f"results:=runs/{run_id}/results.csv" in seen["args"]

        code, out = run(host, "nodes:=learner", "run_id:=other", f"domain_id:={info[0]['domain_id']}")
        assert code == 2
        assert (
            f"domain_id {info[0]['domain_id']}: ROS domain in use on this host by run {base} (launcher pid {first.pid}"
        ) in out
        assert not (runs / "other" / "launch.json").exists()  # refused before anything started
        code, out = run(host, "nodes:=learner", ROS_DOMAIN_ID=str(info[1]["domain_id"]))
        assert (
            code == 2
            and f"$ROS_DOMAIN_ID {info[1]['domain_id']}: ROS domain in use on this host by run {base}-2" in out
        )
        code, out = run(host, "nodes:=learner", f"run_id:={base}")  # a restart while it still runs
        assert code == 2
        assert f"output runs/{base}: in use by run {base} (launcher pid {first.pid}" in out
    finally:
        (host["dir"] / "release").touch()
        outs = [p.communicate(timeout=300)[0] for p in (first, second)]
    assert [first.returncode, second.returncode] == [0, 0], outs
    assert "learner: exit code 0 (finished); no FATAL/ERROR lines" in outs[0]


def test_a_given_run_id_resumes_in_its_folder_after_the_launcher_ended(host):
    for _ in range(2):
        code, out = run(host, "nodes:=learner,actor", "run_id:=again")
        assert code == 0, out
    assert sorted(p.name for p in (host["dir"] / "runs").iterdir()) == ["again"]


def test_claim_domain_skips_held_domains_and_refuses_a_held_explicit_one(host):
    holder_code = (
        "import sys; from dac_ros.ros import launch; d, fd = launch.claim_domain(int(sys.argv[1]), 0); "
        "print('held', flush=True); sys.stdin.read()"
    )
    holder = subprocess.Popen(
        [sys.executable, "-c", holder_code, "7"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env=host["env"],
    )
    try:
        assert holder.stdout.readline() == "held\n"
        domain, fd = launch.claim_domain(None, 7)
        assert domain == 8
        with pytest.raises(ValueError, match=rf"domain_id 7: ROS domain in use on this host by pid {holder.pid} "):
            launch.claim_domain(7, 7)
        with pytest.raises(ValueError, match="domain_id 8: ROS domain in use"):  # held by this process: a clash
            launch.claim_domain(8, 8)
        os.close(fd)
        assert launch.claim_domain(8, 8)[0] == 8
    finally:
        holder.communicate("", timeout=60)


def test_a_domain_reserved_by_the_launchers_parent_is_its_own(host):
    """tests/conftest.py reserves a domain and starts launchers in it: the lock of an ancestor is no clash."""
    (host["dir"] / "locks").mkdir()
    fd = launch.try_lock(host["dir"] / "locks" / "42.lock")
    try:
        code, out = run(host, "nodes:=learner", "run_id:=mine", "domain_id:=42")
        assert code == 0, out
        assert "ROS_DOMAIN_ID=42" in out
    finally:
        os.close(fd)


def test_a_node_that_logged_fatal_and_exited_0_fails_the_launch(host):
    code, out = run(host, "run_id:=f", FAKE_MODE="fatal", FAKE_NODES="actor")
    assert code == 1, out
    assert (
        "[launch] actor: exit code 0 (finished); logged 3 fatal/error line(s) (2 FATAL or traceback, 1 ERROR), "
        "the first: [FATAL] [0.1] [actor]: Exception in 'subscriptions' callback"
    ) in out
    assert "[launch] learner: exit code 0 (finished); no FATAL/ERROR lines" in out
    assert "exit code 1: actor logged FATAL or a traceback" in out
    assert out.rstrip().endswith("[launch] exit code 1")


def test_a_node_that_exited_non_zero_gives_its_code(host):
    code, out = run(host, "run_id:=e", FAKE_MODE="exit3", FAKE_NODES="sim")
    assert code == 3, out
    assert "sim died with exit code 3" in out and "[launch] sim: exit code 3; no FATAL/ERROR lines" in out


@pytest.mark.parametrize("mode, expected", [("wait", 130), ("wait_traceback", 1)])
def test_sigint_with_clean_stops_is_130_and_a_traceback_on_the_way_out_is_1(host, mode, expected):
    proc = start(host, "run_id:=i", FAKE_MODE=mode)
    wait_for([host["dir"] / "runs" / "i" / f"fake_{n}.json" for n in launch.NODES], [proc])
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == expected, out
    assert "stopping learner, actor, sim: SIGINT received" in out
    assert "[launch] sim: exit code 0 (clean shutdown)" in out
    if expected == 1:
        assert (
            "exit code 1: learner, actor, sim logged FATAL or a traceback, or did not stop cleanly (after SIGINT "
            "received)" in out
        )


def test_discovery_range_and_static_peers_reach_the_nodes(host):
    code, out = run(
        host, "nodes:=learner,sim", "run_id:=d1", "discovery:=subnet", "peers:=10.0.0.2,hostb;", ROS_LOCALHOST_ONLY="1"
    )
    assert code == 0, out
    for node in ("learner", "sim"):
        env = json.loads((host["dir"] / "runs" / "d1" / f"fake_{node}.json").read_text())["env"]
        assert env == {
            "ROS_DOMAIN_ID": env["ROS_DOMAIN_ID"],
            "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET",
            "ROS_STATIC_PEERS": "10.0.0.2;hostb",
            "ROS_LOCALHOST_ONLY": None,
        }
    info = json.loads((host["dir"] / "runs" / "d1" / "launch.json").read_text())
    assert (info["discovery"], info["static_peers"]) == ("SUBNET", "10.0.0.2;hostb")
    assert "discovery SUBNET, static peers 10.0.0.2;hostb" in out

    code, out = run(host, "nodes:=learner", "run_id:=d2")  # nothing given: localhost, no peers
    env = json.loads((host["dir"] / "runs" / "d2" / "fake_learner.json").read_text())["env"]
    assert code == 0 and (env["ROS_AUTOMATIC_DISCOVERY_RANGE"], env["ROS_STATIC_PEERS"]) == ("LOCALHOST", None)

    code, out = run(
        host, "nodes:=learner", "run_id:=d3", ROS_AUTOMATIC_DISCOVERY_RANGE="off", ROS_STATIC_PEERS="192.168.1.5"
    )  # from the environment
    env = json.loads((host["dir"] / "runs" / "d3" / "fake_learner.json").read_text())["env"]
    assert code == 0 and (env["ROS_AUTOMATIC_DISCOVERY_RANGE"], env["ROS_STATIC_PEERS"]) == ("OFF", "192.168.1.5")


def test_bad_discovery_peers_and_domain_arguments_are_refused(host, monkeypatch):
    with pytest.raises(
        ValueError,
        match=r"discovery:= 'wide': expected one of localhost, subnet, off, "
        "system_default",
    ):
        launch.Launcher(["discovery:=wide"])
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LAN")
    with pytest.raises(ValueError, match=r"\$ROS_AUTOMATIC_DISCOVERY_RANGE 'LAN'"):
        launch.Launcher([])
    with pytest.raises(ValueError, match="peers:='a b': expected host names"):
        launch.Launcher(["discovery:=localhost", "peers:=a b"])
    with pytest.raises(ValueError, match="domain_id:= 'x': expected an integer"):
        launch.Launcher(["domain_id:=x", "discovery:=localhost"])
    code, out = run(host, "discovery:=wide")
    assert code == 2 and "dac-launch: discovery:= 'wide'" in out


def test_nodes_of_a_killed_launcher_do_not_stay_behind(host):
    proc = start(host, "run_id:=k", FAKE_MODE="wait")
    files = [host["dir"] / "runs" / "k" / f"fake_{n}.json" for n in launch.NODES]
    wait_for(files, [proc])
    pids = [json.loads(f.read_text())["pid"] for f in files]
    proc.kill()  # SIGKILL: the launcher cannot stop its nodes itself
    proc.communicate(timeout=300)
    deadline = time.monotonic() + 300  # a bound for a broken run only
    alive = pids
    while alive:
        assert time.monotonic() < deadline, f"nodes {alive} outlived their SIGKILLed launcher"
        alive = [pid for pid in alive if _running(pid)]
        time.sleep(0.05)


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] if Path(f"/proc/{pid}").exists() else "X"
    return state not in ("Z", "X")  # a zombie has ended (its parent, the launcher, is gone)
