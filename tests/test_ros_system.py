"""The ROS 2 system end to end over real DDS: sim, actor and learner nodes as separate processes, watched
by an rclpy probe inside the test (Status, transitions, policy weights)."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy  # noqa: F401  (fail loudly, not skip, when ROS is not importable)
from dac_msgs.msg import Action, Observation, PolicyWeights, Status, Transition
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter

from dac_ros import mkl
from dac_ros.algos.common.networks import TanhGaussianPolicy
from dac_ros.config import RunConfig
from dac_ros.envs import make_env
from dac_ros.ros import topics
from dac_ros.ros.convert import msg_to_transition, transition_to_msg, weights_to_msg
from dac_ros.run.demos import save_npz
from dac_ros.types import Demonstrations
from dac_ros.types import Transition as TransitionData
from dac_ros.weights import PolicyWeights as PolicyWeightsData
from dac_ros.weights import pack_module

pytestmark = pytest.mark.dds

TASK = "InvertedPendulum-v5"
BASE = {
    "task": TASK,
    "seed": 3,
    "hidden": [32, 32],
    "batch_size": 32,
    "threads": 1,
    "status_period": 0.2,
    "rerun": "none",
}
DAC = {"algorithm": "dac", "disc_hidden": [32, 32], "rnd_hidden": [32, 32], "rnd_epochs": 5}
SAC = {"algorithm": "sac"}
RUN_TIMEOUT = 150


@pytest.fixture(autouse=True)
def project_ros2(monkeypatch):
    """`ros2 run`, `ros2 launch dac_ros train` and the launcher's `ros2 bag play` are the venv shim's commands
    under test: a ROS 2 install on the machine must not take them over (dac_ros.ros.cli)."""
    monkeypatch.setenv("DAC_ROS2_SHIM", "1")


# ---- helpers ---------------------------------------------------------------------------------------------
def demo_transitions(episodes: int = 4, seed: int = 11) -> list[TransitionData]:
    """Stand-in demonstrations (random actions: the protocol, not the policy, is under test)."""
    env, rng, out = make_env(TASK, 10), np.random.default_rng(seed), []
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        for step in range(1000):
            action = rng.uniform(-3, 3, size=1).astype(np.float32)
            next_obs, reward, term, trunc, info = env.step(action)
            out.append(
                TransitionData(
                    len(out),
                    "expert",
                    ep,
                    step,
                    0,
                    TASK,
                    np.float32(obs),
                    action,
                    float(reward),
                    float(info["true_reward"]),
                    np.float32(next_obs),
                    bool(term),
                    bool(trunc),
                )
            )
            obs = next_obs
            if term or trunc:
                break
    return out


def demo_file(path: Path) -> Path:
    save_npz(path, Demonstrations.from_transitions(demo_transitions()))
    return path


class Board:
    """The latest Status of every node, the transitions seen (by seq) and the latest policy weights."""

    def __init__(self, probe):
        self.status: dict[str, Status] = {}
        self.transitions: dict[int, Transition] = {}
        self.arrivals: list[int] = []
        self.resent_differs: list[int] = []
        self.weights: PolicyWeights | None = None
        n = probe.node
        n.create_subscription(
            Status, topics.STATUS, lambda m: self.status.__setitem__(m.node, m), topics.STATUS_SUB_QOS
        )
        n.create_subscription(Transition, topics.TRANSITIONS, self.on_transition, topics.TRANSITIONS_QOS)
        n.create_subscription(PolicyWeights, topics.POLICY, self.on_weights, topics.POLICY_QOS)

    def on_transition(self, m: Transition) -> None:
        if m.actor_id != "actor0":
            return
        if m.seq in self.transitions:  # a re-send (the ack was late): must be the same step
            if msg_to_transition(m).obs.tobytes() != msg_to_transition(self.transitions[m.seq]).obs.tobytes():
                self.resent_differs.append(m.seq)
            return
        self.transitions[m.seq] = m
        self.arrivals.append(m.seq)

    def on_weights(self, m: PolicyWeights) -> None:
        if m.task == TASK and (self.weights is None or m.version > self.weights.version):
            self.weights = m

    def get(self, node: str, field: str, default=0):
        s = self.status.get(node)
        return getattr(s, field) if s is not None else default

    def describe(self) -> str:
        return "\n".join(
            f"{k}: state={s.state} env_step={s.env_step} updates={s.update_step} v{s.policy_version} "
            f"rejected={s.rejected} gaps={s.gaps} dup={s.duplicates} last_error={s.last_error!r}"
            for k, s in sorted(self.status.items())
        )


def wait_for_exit(probe, board, procs, timeout=RUN_TIMEOUT) -> None:
    """Spin the probe until every process in `procs` exited; fail with their logs otherwise."""

    def logs() -> str:
        return board.describe() + "\n" + "\n".join(f"--- {p.name}\n{p.log()[-2500:]}" for p in procs)

    probe.spin_until(lambda: not any(p.alive() for p in procs), timeout, "the run to finish", logs)
    for p in procs:
        assert p.proc.returncode == 0, f"{p.name} exited with {p.proc.returncode}\n{logs()}"


def transition_resends(sim_log: str) -> int:
    """The transition re-sends a lockstep sim made on an ack time-out (its 'done' line): each can reach the
    learner as one duplicate, refused and re-acked. A learner stalled past ack_timeout on a loaded machine
    causes them; nothing else may."""
    m = re.search(r"done: \d+ steps in [\d.]+ s; \d+ observation and (\d+) transition re-sends", sim_log)
    assert m, f"no 'done' line in the sim's log:\n{sim_log[-2000:]}"
    return int(m.group(1))


def expected_version(seq: int, warmup: int) -> int:
    """Lockstep, K=1, W=1: the policy version the action of transition `seq` must come from."""
    return 0 if seq < warmup else seq - warmup + 2


def start_system(nodes, params: dict, actor_params: dict | None = None):
    learner = nodes("learner_node", params)
    actor = nodes("actor_node", actor_params or params)
    sim = nodes("sim_node", params)
    return learner, actor, sim


def set_parameter(probe, node: str, name: str, value):
    """Call NODE/set_parameters for one parameter; the SetParametersResult."""
    client = probe.node.create_client(SetParameters, f"/{node}/set_parameters")
    probe.spin_until(lambda: client.service_is_ready(), 60, f"/{node}/set_parameters")
    future = client.call_async(SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()]))
    probe.spin_until(future.done, 20, f"/{node}/set_parameters reply")
    probe.node.destroy_client(client)
    return future.result().results[0]


# ---- tests -----------------------------------------------------------------------------------------------
def test_lockstep_run_delivers_every_transition_once_in_order(nodes, probe, tmp_path):
    """DAC in lockstep, demonstrations streamed on /dac/demonstrations with the player's end marker."""
    total, warmup = 1000, 900
    params = {
        **BASE,
        **DAC,
        "total_steps": total,
        "warmup_steps": warmup,
        "eval_interval": 500,
        "eval_episodes": 1,
        "results": str(tmp_path / "results.csv"),
        "transition_readers": 2,
    }
    board = Board(probe)
    demos = demo_transitions()
    demo_pub = probe.node.create_publisher(Transition, topics.DEMONSTRATIONS, topics.DEMONSTRATIONS_QOS)
    marker_pub = probe.node.create_publisher(Status, topics.STATUS, topics.STATUS_QOS)
    for t in demos:  # latched (transient_local, keep all): the learner gets them whenever it joins
        demo_pub.publish(transition_to_msg(t))
    marker_pub.publish(Status(node=topics.DEMOS_DONE_NODE, state=topics.DEMOS_DONE_STATE, demo_size=len(demos)))
    procs = start_system(nodes, params)
    wait_for_exit(probe, board, procs)

    learner = board.status["learner"]
    assert learner.state == "done" and learner.env_step == total
    assert learner.demo_size == len(demos)
    assert learner.accepted == total + len(demos) and learner.rejected == 0
    assert learner.gaps == 0 and learner.last_seq == total - 1
    assert learner.update_step == total - warmup + 1  # exactly K=1 update per transition after warm-up
    assert learner.policy_version == learner.update_step + 1
    assert board.arrivals == list(range(total)) and not board.resent_differs  # the sim waited for the probe
    for seq, m in board.transitions.items():
        assert m.policy_version == expected_version(seq, warmup), f"transition {seq} acted with v{m.policy_version}"
    assert board.status["sim"].state == "done" and board.status["sim"].rejected == 0
    rows = (tmp_path / "results.csv").read_text().splitlines()
    assert len(rows) == 3 and rows[1].startswith(f"{TASK},dac,3,500,") and rows[2].startswith(f"{TASK},dac,3,1000,")


def test_sim_holds_its_ack_timeout_while_the_learner_waits_for_late_demonstrations(nodes, probe, tmp_path):
    """Demonstrations published seconds after the sim's first transition, with a 0.5 s ack timeout: the
    learner reports it is collecting them, so the sim re-sends nothing and nothing counts as a duplicate.
    Before the demonstrations go out the timeout becomes 120 s: a late ack on a loaded machine, once the
    learner trains, is a legitimate re-send and not what this test is about. So is a late action (the actor
    process slower than the 1 s default to answer on a loaded machine: seen once in CI beside a study, a
    re-sent observation counted as the sim's one gap), hence an action timeout of 60 s here."""
    total = 300
    params = {
        **BASE,
        **DAC,
        "total_steps": total,
        "warmup_steps": 200,
        "eval_interval": 1000,
        "ack_timeout": 0.5,
        "action_timeout": 60.0,
        "transition_readers": 2,
    }  # readers: the learner and this test's probe
    board = Board(probe)
    procs = start_system(nodes, params)
    probe.spin_until(
        lambda: 0 in board.transitions and board.get("learner", "state", "") == "demonstrations",
        60,
        "the first transition and a learner collecting demonstrations",
        board.describe,
    )
    probe.spin(3.0)  # at least six ack timeouts of holding (a slower machine only holds longer)
    assert board.get("sim", "env_step", -1) <= 1, board.describe()  # the sim is still waiting for its ack
    assert board.get("sim", "gaps") == 0 and "re-sending" not in procs[2].log(), board.describe()
    assert set_parameter(probe, "sim", "ack_timeout", 120.0).successful
    demos = demo_transitions(episodes=2)
    demo_pub = probe.node.create_publisher(Transition, topics.DEMONSTRATIONS, topics.DEMONSTRATIONS_QOS)
    marker_pub = probe.node.create_publisher(Status, topics.STATUS, topics.STATUS_QOS)
    for t in demos:
        demo_pub.publish(transition_to_msg(t))
    marker_pub.publish(Status(node=topics.DEMOS_DONE_NODE, state=topics.DEMOS_DONE_STATE, demo_size=len(demos)))
    wait_for_exit(probe, board, procs)
    learner, sim = board.status["learner"], board.status["sim"]
    assert learner.state == "done" and learner.env_step == total and learner.demo_size == len(demos)
    assert learner.duplicates == 0 and learner.rejected == 0, board.describe()
    assert sim.gaps == 0 and board.arrivals == list(range(total)), board.describe()
    assert "re-sending" not in procs[2].log()


REFERENCE_RUN = """
import json, sys
import dac_ros  # DAC_MKL_DISPATCH applies here, before the first GEMM
import numpy as np
import torch
from dac_ros.config import RunConfig
from dac_ros.run.trainer import InProcessTrainer
fields = json.loads(sys.argv[1])
fields["algo"] = {k: tuple(v) if isinstance(v, list) else v for k, v in fields["algo"].items()}
run = RunConfig(**fields)
torch.set_num_threads(1)
trainer = InProcessTrainer(run)
seen = []
add = trainer.core.add_transition
trainer.core.add_transition = lambda t: (seen.append(t), add(t))[1]
evaluations = trainer.train()
final = trainer.core.weights()
np.savez(
    sys.argv[2],
    **{f: np.array([getattr(t, f) for t in seen]) for f in (
        "seq", "episode_id", "step", "policy_version", "terminated", "truncated", "reward", "obs", "action", "next_obs"
    )},
    eval_step=np.array([e.env_step for e in evaluations]),
    eval_version=np.array([e.policy_version for e in evaluations]),
    eval_return=np.array([e.mean_return for e in evaluations]),
    weights_version=np.array(final.version),
    weights=np.frombuffer(final.data.tobytes(), np.uint8),
)
"""
"""The in-process trainer's run in a fresh interpreter (DAC_MKL_DISPATCH acts on a whole process from its first
GEMM): its transitions, evaluations and final policy, as arrays."""


def in_process_reference(run: RunConfig, tmp_path: Path) -> dict:
    """What InProcessTrainer(run) produces (one torch thread), in a subprocess with this process's environment."""
    import dataclasses
    import json

    out = tmp_path / "reference.npz"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    fields = {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(run).items()}
    fields["algo"] = {k: list(v) if isinstance(v, tuple) else v for k, v in run.algo.items()}
    p = subprocess.run(
        [sys.executable, "-c", REFERENCE_RUN, json.dumps(fields), str(out)],
        env=env,
        capture_output=True,
        text=True,
        timeout=RUN_TIMEOUT + 300,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    with np.load(out) as z:
        return {k: z[k] for k in z.files}


OTHER_DISPATCH = "vendor" if mkl.auto_isa_cpu() else "isa"
"""The MKL kernel choice the default (auto) does not make on this CPU (dac_ros/mkl.py)."""


@pytest.mark.parametrize(
    "compile_update, dispatch",
    [(False, "auto"), (True, "auto"), (False, OTHER_DISPATCH)],
    ids=["eager", "compiled", "eager-mkl-other"],
)
def test_lockstep_over_dds_equals_in_process_trainer(compile_update, dispatch, nodes, probe, tmp_path, monkeypatch):
    """Same seed and RunConfig: the same transitions, evaluation returns and final policy as InProcessTrainer,
    eagerly and with the update compiled (compile:=true: the learner node compiles before it spins), under the
    default DAC_MKL_DISPATCH (auto) and under the MKL kernels auto does not pick here (vendor on an AMD CPU with
    AVX-512, isa elsewhere), the same in every process (dac_ros/mkl.py)."""
    monkeypatch.setenv("DAC_MKL_DISPATCH", dispatch)  # the nodes and the reference inherit it
    total, warmup = 600, 450
    demos = demo_file(tmp_path / "demos.npz")
    params = {
        **BASE,
        **DAC,
        "compile": compile_update,
        "total_steps": total,
        "warmup_steps": warmup,
        "eval_interval": 300,
        "eval_episodes": 2,
        "demos": str(demos),
        "results": str(tmp_path / "dds.csv"),
        "transition_readers": 2,
    }  # the learner and this test's probe: it must see every transition
    board = Board(probe)
    procs = start_system(nodes, params)
    wait_for_exit(probe, board, procs, RUN_TIMEOUT + (300 if compile_update else 0))  # a cold compile: 30-70 s
    isa = dispatch == "isa" or (dispatch == "auto" and mkl.auto_isa_cpu())
    assert ("| MKL isa" in (tmp_path / "dds.csv").read_text()) == isa, "the rows do not record the dispatch"

    algo = {
        k: tuple(v) if isinstance(v, list) else v
        for k, v in params.items()
        if k in ("hidden", "batch_size", "warmup_steps", "disc_hidden", "rnd_hidden", "rnd_epochs", "compile")
    }
    run = RunConfig(
        task=TASK,
        algorithm="dac",
        seed=3,
        total_steps=total,
        eval_interval=300,
        eval_episodes=2,
        demos=str(demos),
        algo=algo,
    )
    ref = in_process_reference(run, tmp_path)

    assert len(ref["seq"]) == total and sorted(board.transitions) == list(range(total))
    for i, seq in enumerate(ref["seq"]):
        d = msg_to_transition(board.transitions[int(seq)])
        assert (d.episode_id, d.step, d.policy_version, d.terminated, d.truncated) == tuple(
            ref[f][i].item() for f in ("episode_id", "step", "policy_version", "terminated", "truncated")
        ), f"transition {seq}"
        for f in ("obs", "action", "next_obs"):
            assert getattr(d, f).tobytes() == ref[f][i].tobytes(), f"transition {seq}: {f} differs"
        assert np.float32(d.reward) == np.float32(ref["reward"][i])
    dds_rows = [r.split(",") for r in (tmp_path / "dds.csv").read_text().splitlines()[1:]]
    assert [int(r[3]) for r in dds_rows] == ref["eval_step"].tolist() == [300, 600]
    for row, version, mean_return in zip(dds_rows, ref["eval_version"], ref["eval_return"]):
        assert int(row[4]) == int(version)
        assert float(row[5]) == pytest.approx(float(mean_return), rel=1e-12, abs=1e-9)
    assert board.weights is not None and board.weights.version == int(ref["weights_version"])
    assert bytes(memoryview(board.weights.data)) == ref["weights"].tobytes(), "final policies differ"
    learner_log = procs[0].log()
    assert ("compiling the dac update before the run starts" in learner_log) == compile_update, learner_log[-2000:]


def test_restarted_actor_gets_latest_weights_and_run_continues(nodes, probe, tmp_path):
    total, warmup = 800, 500
    params = {
        **BASE,
        **SAC,
        "total_steps": total,
        "warmup_steps": warmup,
        "eval_interval": 0,
        "eval_episodes": 1,
        "action_timeout": 0.3,
    }
    board = Board(probe)
    learner, actor, sim = start_system(nodes, params)
    probe.spin_until(lambda: board.get("learner", "env_step") >= warmup + 50, RUN_TIMEOUT, "training", board.describe)
    actor.kill(signal.SIGKILL)
    assert actor.wait(10) == -signal.SIGKILL
    probe.spin_until(lambda: board.get("sim", "gaps") >= 3, 30, "the sim to re-send", board.describe)
    probe.spin(1.0)  # a Status sent before the re-sends began may arrive late on a loaded machine
    stalled_at = board.get("sim", "env_step")
    probe.spin(1.0)
    assert board.get("sim", "env_step") == stalled_at  # waiting for an actor, nothing lost
    # restarted through the `ros2 run` shim, as an operator would
    restarted = nodes("ros2", params, name="actor", extra=["run", "sim_node", "actor_node"])
    wait_for_exit(probe, board, [learner, sim, restarted])

    s = board.status["learner"]
    assert s.env_step == total and s.gaps == 0 and s.update_step == total - warmup + 1
    # the learner got every transition once (its counters); the probe, whose discovery of the sim may end
    # after the sim's first steps on a loaded machine (seen: from seq 437), every one from then on
    first = min(board.transitions)
    assert first < stalled_at and sorted(board.transitions) == list(range(first, total)), board.describe()
    for seq, m in board.transitions.items():  # after the restart too: the latched latest weights were used
        assert m.policy_version == expected_version(seq, warmup), f"transition {seq} acted with v{m.policy_version}"
    assert board.status["actor"].policy_version == s.policy_version


def test_bad_input_is_rejected_counted_and_the_run_goes_on(nodes, probe, tmp_path):
    # A long warm-up (fast steps, no updates): the run must outlast the injections and the parameter calls
    # below, each of which waits for its service's discovery (seconds on a loaded machine).
    total, warmup = 3000, 2900
    params = {**BASE, **SAC, "total_steps": total, "warmup_steps": warmup, "eval_interval": 0, "eval_episodes": 1}
    board = Board(probe)
    bad_task = nodes("sim_node", {**params, "task": "Nope-v0"}, name="sim_bad_task")
    learner, actor, sim = start_system(nodes, params)
    probe.spin_until(lambda: board.get("learner", "env_step") >= 100, RUN_TIMEOUT, "100 steps", board.describe)
    n = probe.node
    transitions = n.create_publisher(Transition, topics.TRANSITIONS, topics.TRANSITIONS_QOS)
    policy = n.create_publisher(PolicyWeights, topics.POLICY, topics.POLICY_QOS)
    actions = n.create_publisher(Action, topics.ACTION, topics.STEP_QOS)
    observations = n.create_publisher(Observation, topics.OBSERVATION, topics.STEP_QOS)
    probe.spin_until(
        lambda: (
            transitions.get_subscription_count() >= 2
            and policy.get_subscription_count() >= 2
            and actions.get_subscription_count() >= 1
            and observations.get_subscription_count() >= 1
        ),
        20,
        "the nodes to match the injectors",
    )

    def transition(actor_id, seq, obs_dim=4, act=(0.5,), task=TASK):
        return transition_to_msg(
            TransitionData(
                seq,
                actor_id,
                0,
                seq,
                0,
                task,
                np.zeros(obs_dim, np.float32),
                np.array(act, np.float32),
                0.0,
                0.0,
                np.zeros(obs_dim, np.float32),
                False,
                False,
            )
        )

    transitions.publish(transition("intruder-shape", 0, obs_dim=3))
    transitions.publish(transition("intruder-nan", 0, act=(float("nan"),)))
    transitions.publish(transition("intruder-task", 0, obs_dim=11, act=(0, 0, 0), task="Hopper-v5"))
    for seq in (0, 1, 3, 3):  # a gap (2 missing) and a duplicate (3 again)
        transitions.publish(transition("intruder", seq))
    hopper = TanhGaussianPolicy(11, 3, (8, 8), -np.ones(3), np.ones(3))
    layout, data = pack_module(hopper, {"kind": "TanhGaussianPolicy", "obs_dim": 11, "act_dim": 3, "hidden": [8, 8]})
    policy.publish(weights_to_msg(PolicyWeightsData(10**9, "sac", "Hopper-v5", 11, 3, layout, data)))
    # the actor has it (keep last 1: the next weights would replace it in the publisher's history)
    probe.spin_until(
        lambda: board.get("actor", "rejected_task") >= 1, 60, "the actor to refuse Hopper's weights", board.describe
    )
    small = TanhGaussianPolicy(4, 1, (8, 8), -3 * np.ones(1), 3 * np.ones(1))
    layout, data = pack_module(small, {"kind": "TanhGaussianPolicy", "obs_dim": 4, "act_dim": 1, "hidden": [8, 8]})
    policy.publish(weights_to_msg(PolicyWeightsData(10**9 + 1, "sac", TASK, 4, 1, layout, data)))
    actions.publish(Action(seq=0, actor_id="actor0", action=[0.1, 0.2]))
    actions.publish(Action(seq=0, actor_id="actor0", action=[float("inf")]))
    actions.publish(Action(seq=0, actor_id="someone-else", action=[0.1]))
    observations.publish(Observation(seq=10**9, actor_id="actor0", obs=[0.0] * 7))

    results = {
        ("sim", "task", "Nope-v0"): "unknown task 'Nope-v0'",
        ("sim", "eval_episodes", -1): "out of range",
        ("learner", "batch_size", 0): "out of range",
        ("learner", "total_steps", 5): "fixed while learner runs",
        ("actor", "seed", 1.5): "not an integer",
    }
    for (node, name, value), reason in results.items():
        r = set_parameter(probe, node, name, value)
        assert not r.successful and reason in r.reason, f"{node}.{name}={value}: {r.reason!r}"
    assert set_parameter(probe, "sim", "action_timeout", 2.0).successful  # a runtime setting

    # the intruder's seq 2 never came: a run with a transition missing exits 1 and says so (the others exit 0)
    probe.spin_until(
        lambda: not any(p.alive() for p in (learner, actor, sim)), RUN_TIMEOUT, "the run to finish", board.describe
    )
    assert (learner.proc.returncode, actor.proc.returncode, sim.proc.returncode) == (1, 0, 0), learner.log()[-3000:]
    assert "run incomplete, exiting with code 1: 1 transition(s) never arrived (intruder seq 2..2)" in learner.log(), (
        learner.log()[-3000:]
    )
    lr, ac, sm = board.status["learner"], board.status["actor"], board.status["sim"]
    # The intruder's three valid transitions were accepted and count against the learner's budget, so the
    # learner is done three transitions before the sim's last one (those are acked, not trained on).
    assert lr.env_step == total
    assert f"consumed per actor: actor0 {total - 3} (seq 0..{total - 4}), intruder 3" in learner.log()
    assert (lr.rejected_shape, lr.rejected_nonfinite, lr.rejected_task, lr.gaps, lr.duplicates) == (1, 1, 1, 1, 1)
    assert lr.rejected == 4 + 2  # + the two rejected parameter changes
    assert (ac.rejected_task, ac.rejected_shape, ac.rejected) == (2, 1, 4)
    assert (sm.rejected_shape, sm.rejected_nonfinite, sm.rejected_task, sm.rejected) == (1, 1, 1, 5)
    log = learner.log()
    assert "intruder-shape" in log and "obs has 3 values, expected 4" in log and "1 seq(s) missing (2..2)" in log
    assert "non-finite action[0]=nan" in log and "seq already seen (last accepted 3)" in log
    assert "for task 'Hopper-v5'" in actor.log() and "hidden layers [8, 8]" in actor.log()
    assert bad_task.wait(60) == 2 and "unknown task 'Nope-v0'" in bad_task.log()


def launch(args: list[str], log: Path, timeout: float, probe) -> str:
    """Run `ros2 launch dac_ros train ARGS` to the end while the probe spins; its output."""
    code, out = probe.run(
        [str(Path(sys.executable).parent / "ros2"), "launch", "dac_ros", "train", *args],
        log,
        timeout,
        "the launch to finish",
    )
    assert code == 0, out[-4000:]
    return out


def test_launcher_free_running_respects_the_replay_ratio_then_resumes(domain_id, probe, tmp_path):
    """`ros2 launch dac_ros train mode:=free`: every node at its own pace, updates/transition <= cap; then
    the same output again with more steps (lockstep): learner and sim resume from their checkpoints."""
    total, warmup, cap, more = 1500, 1200, 0.5, 200
    board = Board(probe)
    params = {
        **BASE,
        **SAC,
        "mode": "free",
        "total_steps": total,
        "warmup_steps": warmup,
        "eval_interval": 0,
        "eval_episodes": 1,
        "replay_ratio": cap,
        "rerun": "rrd",
    }
    run = tmp_path / "resumable"  # = <rerun_dir>/<run_id>: the Rerun part files go to run/rerun
    common = [f"domain_id:={domain_id}", f"output:={run}", "run_id:=resumable"]
    out = launch(
        [f"{k}:={v}".replace(" ", "") for k, v in params.items()] + common, tmp_path / "launch1.log", RUN_TIMEOUT, probe
    )
    assert "all nodes finished" in out and f"results: {run / 'results.csv'}" in out
    s = board.status["learner"]
    assert s.env_step + s.gaps == total and s.gaps == 0
    assert s.duplicates == 0, board.describe()  # the sim re-sends nothing in flight at the learner's first position
    assert 0 < s.update_step <= cap * (s.env_step - warmup + 1)
    first_updates = s.update_step
    assert f"learner statistics: {run / 'train_stats.csv'}" in out
    from dac_ros.run.train_stats import read_train_stats

    steps, _ = read_train_stats(run / "train_stats.csv")["loss/q"]
    assert 0 < steps[-1] <= total  # the one window (default 5000 steps) written at the stop, at its last report
    ckpt = run / "checkpoints"
    assert (ckpt / "learner" / "state.json").exists() and (ckpt / "sim_actor0.json").exists()

    from dac_ros.run.evaluation import EvaluationRecord, append_csv

    # a row as a predecessor killed after its last checkpoint would have left: the resumed learner drops it
    append_csv(run / "results.csv", EvaluationRecord(TASK, "sac", BASE["seed"], total + 100, 1, [0.0], "lost"))
    params.update(mode="lockstep", total_steps=total + more)
    out = launch(
        [f"{k}:={v}".replace(" ", "") for k, v in params.items()] + common, tmp_path / "launch2.log", RUN_TIMEOUT, probe
    )
    assert f"resumed from {run / 'checkpoints' / 'learner'}: {total} transitions" in out
    assert f"resumed from {run / 'checkpoints' / 'sim_actor0.json'} at step {total}" in out
    assert f"dropped 1 row(s) past step {total}" in out
    s = board.status["learner"]
    assert s.env_step == total + more and s.update_step == first_updates + more  # lockstep: K=1 per new step
    rows = (run / "results.csv").read_text().splitlines()
    assert [r.split(",")[3] for r in rows[1:]] == [str(total), str(total + more)]
    steps, _ = read_train_stats(run / "train_stats.csv")["loss/q"]
    assert steps[-1] == total + more and (steps[:-1] <= total).all()  # the resumed launch's window appended
    # the resumed launch wrote second parts beside the first launch's, which it left as they were
    assert {p.name for p in (run / "rerun").glob("*.rrd")} == {
        f"{n}{k}.rrd" for n in ("learner", "sim", "actor") for k in ("", ".1")
    }
    assert f"rerun: {run / 'rerun'}" in out


def test_launcher_stops_everything_when_a_node_dies(domain_id, probe, tmp_path):
    board = Board(probe)
    args = [
        f"{k}:={v}".replace(" ", "")
        for k, v in {**BASE, **SAC, "total_steps": 10**6, "warmup_steps": 10**6, "eval_episodes": 0}.items()
    ]
    log = open(tmp_path / "launch.log", "w")
    proc = subprocess.Popen(
        [
            str(Path(sys.executable).parent / "dac-launch"),
            *args,
            f"domain_id:={domain_id}",
            f"output:={tmp_path / 'run'}",
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        probe.spin_until(lambda: board.get("learner", "env_step") >= 50, RUN_TIMEOUT, "50 steps", board.describe)
        actor_pid = int(re.search(r"started actor \(pid (\d+)\)", (tmp_path / "launch.log").read_text()).group(1))
        os.kill(actor_pid, signal.SIGKILL)
        deadline = time.monotonic() + 60
        while proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        log.close()
    out = (tmp_path / "launch.log").read_text()
    assert proc.returncode == 128 + signal.SIGKILL, out[-4000:]
    assert "actor died with exit code -9 (killed by SIGKILL)" in out
    assert re.search(r"stopping (learner, sim|sim, learner): actor died", out)
    assert "learner stopped with exit code 0" in out and "sim stopped with exit code 0" in out


@pytest.mark.parametrize(
    "algorithm,steps,updates",
    [("gail", 2200, 2), ("pofd", 2200, 2), ("pofd_bc", 2200, 2), ("ddpgfd", 400, 400 - 100 + 1)],
)
def test_every_baseline_runs_through_the_launcher_with_one_parameter(
    algorithm, steps, updates, domain_id, probe, tmp_path
):
    """`algorithm:=NAME` is the only change: the same nodes, protocol and result files serve each baseline."""
    board = Board(probe)
    params = {
        **BASE,
        "algorithm": algorithm,
        "total_steps": steps,
        "eval_interval": steps,
        "eval_episodes": 1,
        "demos": str(demo_file(tmp_path / "demos.npz")),
        "rerun": "none",
    }
    if algorithm == "ddpgfd":
        params.update(warmup_steps=100, pretrain_updates=0)
    else:
        params.update(rollout_steps=1000)
    run = tmp_path / algorithm
    out = launch(
        [f"{k}:={v}".replace(" ", "") for k, v in params.items()]
        + [f"domain_id:={domain_id}", f"output:={run}", f"run_id:={algorithm}"],
        tmp_path / "launch.log",
        RUN_TIMEOUT,
        probe,
    )
    assert "all nodes finished" in out
    assert "deprecated" not in out, [line for line in out.splitlines() if "deprecated" in line]  # rcl's remap warning
    s = board.status["learner"]
    assert s.env_step == steps and s.update_step == updates and s.rejected == 0
    rows = (run / "results.csv").read_text().splitlines()
    assert rows[1].split(",")[:4] == [TASK, algorithm, "3", str(steps)]
