"""How a node process ends: the exit watchdog (a shutdown that hangs still ends, with the node's exit code and
every thread's stack) and the launcher's stack dump of a node that does not finish in its grace time."""

from __future__ import annotations

import subprocess
import sys
import textwrap

from dac_ros.ros.launch import Child, Launcher


def run_python(code: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=timeout
    )


def test_armed_watchdog_ends_a_hung_shutdown_with_the_nodes_exit_code_and_its_stacks():
    p = run_python("""
        import time
        from dac_ros.ros.node_main import ExitWatchdog
        def hung_teardown():
            time.sleep(600)  # run_python's 60 s timeout fails the test if nothing ends it
        ExitWatchdog().arm(0.5, 3, "shutting down")
        hung_teardown()
        """)
    assert p.returncode == 3, p.stderr
    assert "shutting down did not end within 0.5 s; exiting with code 3" in p.stderr
    assert "hung_teardown" in p.stderr  # the stack names where it hung


def test_armed_watchdog_ends_a_shutdown_hung_in_c_holding_the_gil_with_the_nodes_exit_code():
    """The hang CI saw once: rclpy's C++ node destroy never returned and held the GIL, so no Python timer
    could run. A PyDLL call holds the GIL the same way; the native timer still ends the process with the
    node's code (not faulthandler's 1), after faulthandler printed the stacks."""
    p = run_python("""
        import ctypes
        from dac_ros.ros.node_main import ExitWatchdog
        def hung_in_c_holding_the_gil():
            ctypes.PyDLL(None).sleep(600)  # libc sleep without releasing the GIL
        ExitWatchdog().arm(0.5, 3, "shutting down")
        hung_in_c_holding_the_gil()
        """)
    assert p.returncode == 3, p.stderr
    assert "hung_in_c_holding_the_gil" in p.stderr  # faulthandler's C-level dump, 5 s after the deadline


def test_cancelled_native_exit_timer_does_not_fire():
    p = run_python("""
        import time
        from dac_ros.ros.node_main import _NativeExitTimer
        t = _NativeExitTimer()
        assert t.start(0.3, 4)
        t.cancel()
        time.sleep(1.0)
        print("ran on")
        """)
    assert p.returncode == 0 and "ran on" in p.stdout, p.stderr


def test_disarmed_watchdog_lets_the_process_run_on():
    """Each timer thread is joined: it ends either cancelled (the process runs on) or by firing, which ends the
    process with the watchdog's code. Armed for 20 s, so a slow machine cannot fire one before the disarm; a
    broken disarm still fires well within run_python's 60 s."""
    p = run_python("""
        from dac_ros.ros.node_main import ExitWatchdog
        w = ExitWatchdog()
        w.arm(20, 3, "x")
        first = w.timer
        w.arm(20, 4, "y")  # re-arming replaces the first
        second = w.timer
        first.join()
        w.disarm()
        second.join()
        print("ran on")
        """)
    assert p.returncode == 0 and "ran on" in p.stdout, p.stderr
    assert "did not end" not in p.stderr


def test_launcher_dumps_the_stacks_of_a_node_that_outlives_its_grace(tmp_path, capsys):
    """The quick node finishes only once the stuck one has its SIGUSR1 handler (a ready file), so the grace
    time counts from a stuck node that can answer, however slowly either process started."""
    launcher = Launcher(["task:=InvertedPendulum-v5", "grace:=1", f"output:={tmp_path / 'run'}", "domain_id:=1"])
    ready = tmp_path / "stuck.ready"
    stuck = textwrap.dedent(f"""
        import faulthandler, pathlib, signal, sys, time
        faulthandler.register(signal.SIGUSR1, all_threads=True)
        print("stuck up", flush=True)
        pathlib.Path({str(ready)!r}).touch()
        def waiting_for_ever():
            while True:
                time.sleep(0.05)
        waiting_for_ever()
        """)
    quick = textwrap.dedent(f"""
        import pathlib, time
        while not pathlib.Path({str(ready)!r}).exists():
            time.sleep(0.05)
        print("quick done")
        """)
    launcher.children = [Child("quick", [sys.executable, "-c", quick]), Child("stuck", [sys.executable, "-c", stuck])]
    launcher.start()
    code = launcher.supervise()
    for child in launcher.children:  # every relayed line is in our stdout and in the log files
        child.reader.join(timeout=120)
        assert not child.reader.is_alive(), f"{child.name}'s output still not drained"
    out = capsys.readouterr().out
    assert code == 1
    assert "stuck has not finished; its stacks (SIGUSR1) follow" in out
    assert "[stuck] " in out and "waiting_for_ever" in out  # the relayed faulthandler dump
    assert "stopping stuck: stuck did not finish within 1.0 s of the first node" in out
    assert (tmp_path / "run" / "logs" / "stuck.log").read_text().count("waiting_for_ever") >= 1
