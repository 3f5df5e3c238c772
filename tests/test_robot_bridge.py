"""The robot bridge's logic without DDS (dac_ros/robot/): the YAML's checks, the observation assembly, limits
and the rate limit, the hold on a late answer, the e-stop, a learner that goes away, stale observations, rewards
(delayed with the project's wrapper), episode ends and resets, and the bridge as a sender of dac_ros.link."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from dac_ros.robot import RobotConfigError, parse_config
from dac_ros.robot.assembly import BridgeInputError
from dac_ros.robot.bridge import FINAL_WAIT, Bridge

BASE = {
    "task": "InvertedPendulum-v5",
    "rate_hz": 50,
    "observation": {
        "max_age": 0.05,
        "sources": [
            {"type": "joint_state", "topic": "/joint_states", "field": "position", "joints": ["slider", "hinge"]},
            {"type": "joint_state", "topic": "/joint_states", "field": "velocity", "joints": ["slider", "hinge"]},
        ],
    },
    "action": {
        "controller": "effort_controller",
        "joints": ["slider"],
        "lower": [-3.0],
        "upper": [3.0],
        "max_rate": [50.0],
        "hold": "zero",
    },
    "reward": {"topic": "/reward"},
    "episode": {"max_steps": 5, "termination": "dac_ros.robot.tasks:inverted_pendulum_terminated"},
    "safety": {"estop_topic": "/estop", "learner_timeout": 1.0},
}


def config(**changes):
    """BASE with `section={...}` merged in (a None value removes the field)."""
    data = copy.deepcopy(BASE)
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            for k, v in value.items():
                if v is None:
                    data[key].pop(k, None)
                else:
                    data[key][k] = v
        elif value is None:
            data.pop(key, None)
        else:
            data[key] = value
    return data


class Rig:
    """A bridge on a fake clock, with a robot whose pendulum state the test sets."""

    def __init__(self, data=None, **kwargs):
        self.t = 100.0
        self.cfg = parse_config(data or config())
        kwargs.setdefault("total_steps", 1000)
        self.bridge = Bridge(self.cfg, now=lambda: self.t, **kwargs)
        self.state = np.array([0.0, 0.0, 0.0, 0.0])
        self.commands: list[np.ndarray] = []
        self.transitions = []
        self.episodes = []
        self.resets = 0

    def take(self, out):
        if out.command is not None:
            self.commands.append(out.command)
        self.transitions += out.publish
        if out.episode is not None:
            self.episodes.append(out.episode)
        self.resets += int(out.reset)
        return out

    def sense(self, stamp=None):
        s = self.state
        self.bridge.on_joint_state(
            "/joint_states", ["hinge", "slider"], [s[1], s[0]], [s[3], s[2]], [], self.t if stamp is None else stamp
        )
        self.bridge.on_reward(1.0)

    def tick(self, answer=0.5, sense=True, version=3):
        """One period: fresh sensing, the tick, and (answer not None) the actor's answer 1 ms later."""
        self.bridge.on_learner()
        if sense:
            self.sense()
        out = self.take(self.bridge.tick())
        if out.request is not None and answer is not None:
            self.t += 0.001
            self.take(self.bridge.on_action(out.request.seq, [answer], version))
            self.t += 0.019
        else:
            self.t += 0.02
        return out


# ---- the YAML ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "data,line",
    [
        (config(action={"controller": None}), "action.controller: missing field"),
        (
            config(episode={"max_stepz": 3}),
            "episode.max_stepz: unknown field (known here: end_topic, max_steps, "
            "reset_service, reset_timeout, termination)",
        ),
        (config(rate_hz="fast"), "rate_hz: expected a finite number > 0, got 'fast'"),
        (
            config(action={"lower": [-3.0, 1.0]}),
            "action.lower: expected a list of 1 finite numbers (one per joint), got [-3.0, 1.0]",
        ),
        (config(action={"hold": "brake"}), "action.hold: expected one of zero, last, got 'brake'"),
        (
            config(reward={"function": "dac_ros.robot.tasks:inverted_pendulum_reward"}),
            "reward: expected exactly one of topic (std_msgs/Float64) and function (module:function)",
        ),
        (
            config(episode={"termination": "dac_ros.robot.tasks:nope"}),
            "episode.termination: module 'dac_ros.robot.tasks' has no 'nope'",
        ),
        (
            config(
                observation={
                    "sources": [
                        {
                            "type": "joint_state",
                            "topic": "/joint_states",
                            "field": "position",
                            "joints": ["slider", "hinge"],
                        }
                    ]
                }
            ),
            "observation.sources: give 2 values (2 (joint_state /joint_states position)); InvertedPendulum-v5 "
            "observations have 4",
        ),
        (
            config(observation={"sources": [{"type": "lidar", "topic": "/scan"}]}),
            "observation.sources[0].type: expected one of joint_state, float64_array, pose, twist, imu, got 'lidar'",
        ),
        (config(task="Nope-v1"), "task: unknown task 'Nope-v1'"),
        (
            config(tick_on="/standin/reward"),
            "tick_on: '/standin/reward' is not one of the observation's topics (/joint_states)",
        ),
    ],
)
def test_config_errors_name_the_field_in_one_line(data, line):
    with pytest.raises(RobotConfigError) as e:
        parse_config(data, "robot.yaml")
    text = str(e.value)
    assert "\n" not in text
    assert text.startswith(f"robot config robot.yaml: {line}"), text


def test_config_defaults_and_topic():
    cfg = parse_config(config())
    assert cfg.observation.size == 4 and cfg.action.topic == "/effort_controller/commands"
    assert cfg.action.deadline == pytest.approx(0.01)  # half the period
    assert cfg.reward.delay is None and cfg.standin is None


# ---- assembly ------------------------------------------------------------------------------------------------
def test_assembly_by_joint_name_and_extra_sources_in_declared_order():
    sources = [
        {"type": "float64_array", "topic": "/extra", "size": 1},
        {"type": "joint_state", "topic": "/joint_states", "field": "effort", "joints": ["b"]},
        {"type": "joint_state", "topic": "/joint_states", "field": "position", "joints": ["a"], "clip": [-1, 1]},
        {"type": "pose", "topic": "/pose"},
        {"type": "imu", "topic": "/imu"},
    ]
    cfg = parse_config(config(observation={"sources": sources}), check_task=False)
    t = [5.0]
    bridge = Bridge(cfg, total_steps=10, now=lambda: t[0])
    bridge.on_joint_state("/joint_states", ["b", "a"], [10.0, 20.0], [0.0, 0.0], [7.0, 8.0], stamp=4.0)
    assert bridge.assembler.assemble().missing == "/extra (float64_array)"
    bridge.on_source("/extra", [0.5])
    bridge.on_source("/pose", list(range(7)), stamp=4.5)
    bridge.on_source("/imu", [9.0] * 10, stamp=4.9)
    a = bridge.assembler.assemble()
    assert a.obs.tolist() == [0.5, 7.0, 1.0, *range(7), *[9.0] * 10]  # position of a (20) clipped to 1
    assert a.stamp == 4.0 and a.age(5.0) == pytest.approx(1.0)  # the oldest part: the JointState
    with pytest.raises(BridgeInputError, match=r"sources\[0\] \(float64_array /extra\): 2 values, declared 1"):
        bridge.on_source("/extra", [1.0, 2.0])


def test_unknown_joint_name_is_a_clear_error():
    rig = Rig()
    with pytest.raises(BridgeInputError) as e:
        rig.bridge.on_joint_state("/joint_states", ["slider", "pole"], [0, 0], [0, 0], [], 1.0)
    assert str(e.value) == (
        "observation.sources[0] (joint_state /joint_states): joint 'hinge' is not in the "
        "JointState (its joints: slider, pole)"
    )
    with pytest.raises(BridgeInputError, match="the JointState has 2 names and 0 velocity values"):
        rig.bridge.on_joint_state("/joint_states", ["slider", "hinge"], [0, 0], [], [], 1.0)


# ---- limits, rate limit, hold --------------------------------------------------------------------------------
def test_limits_and_rate_limit():
    rig = Rig()  # max_rate 50/s at 50 Hz: 1.0 per step; limits +-3
    for target in (10.0, 10.0, 10.0, 10.0, -0.5, 0.0):
        rig.tick(answer=target)
    sent = [float(c[0]) for c in rig.commands]
    assert sent == [1.0, 2.0, 3.0, 3.0, 2.0, 1.0]  # +1 per step, clipped at 3, then down by at most 1
    assert [float(t.action[0]) for t in rig.transitions] == sent[:5]  # the transitions record what was sent
    assert rig.bridge.stats.clipped == 6


@pytest.mark.parametrize("hold,expected", [("zero", 0.0), ("last", 0.5)])
def test_hold_on_late_answer(hold, expected):
    rig = Rig(config(action={"hold": hold}))
    rig.tick()  # request 0 answered: 0.5
    out = rig.tick(answer=None)  # request 1: no answer
    assert rig.commands[-1].tolist() == [0.5]
    rig.t -= 0.02 - rig.cfg.action.deadline - 0.001  # just past the deadline
    held = rig.take(rig.bridge.poll())
    assert held.command.tolist() == [expected] and rig.bridge.stats.late == 1
    late = rig.bridge.on_action(out.request.seq, [1.0], 3)  # the answer, too late: dropped
    assert late.command is None and rig.bridge.stats.late_answers == 1
    # its latency counts among the answers' (not among those within the deadline), once
    stats = rig.bridge.stats
    assert len(stats.latencies) == 1 and len(stats.answers) == 2
    assert stats.answers[-1] == pytest.approx(rig.cfg.action.deadline + 0.001)
    rig.bridge.on_action(out.request.seq, [1.0], 3)  # a duplicate
    assert len(stats.answers) == 2 and "over 2 answers (1 within the deadline)" in stats.line()
    seq, tick, published, answered = stats.timing[-1]  # the measurement's row (DAC_ROBOT_TIMING)
    assert seq == out.request.seq and answered - tick == pytest.approx(stats.answers[-1]) and published != published
    rig.t += 0.02
    rig.tick()
    t = rig.transitions[-1]
    assert t.seq == 1 and t.action.tolist() == [expected] and t.policy_version == 0  # what was sent


def test_late_answer_before_poll_holds_at_the_tick():
    rig = Rig()
    rig.tick()
    rig.tick(answer=None)
    out = rig.tick()  # no poll in between: the tick finds the step unanswered
    assert rig.bridge.stats.late == 1 and rig.transitions[-1].action.tolist() == [0.5]  # what the robot kept
    assert out.request is not None


# ---- e-stop, learner gone, stale -----------------------------------------------------------------------------
def test_estop_holds_and_pauses_collection_until_released():
    rig = Rig()
    for _ in range(3):
        rig.tick()
    assert len(rig.transitions) == 2
    out = rig.take(rig.bridge.on_estop(True))
    assert out.command.tolist() == [0.0] and rig.bridge.current is None
    for _ in range(5):
        out = rig.tick()
        assert out.request is None and out.command.tolist() == [0.0]
    assert len(rig.transitions) == 2 and rig.bridge.stats.estops == 1 and rig.bridge.stats.dropped == 1
    rig.take(rig.bridge.on_estop(False))
    for _ in range(3):
        rig.tick()
    after = rig.transitions[2:]
    assert [t.step for t in after] == [0, 1] and {t.episode_id for t in after} == {1}  # a new episode


def test_learner_gone_holds_and_resumes():
    rig = Rig()
    rig.tick()
    rig.tick()
    rig.t += 1.5  # nothing from the learner for more than learner_timeout
    rig.sense()
    out = rig.take(rig.bridge.tick())
    assert out.request is None and out.command.tolist() == [0.0]
    assert any("nothing from the learner" in n for n, _ in out.notes)
    rig.tick()  # it is back (on_learner in tick())
    assert rig.bridge.phase == "running"


def test_stale_observation_skips_the_step_and_is_counted():
    rig = Rig()
    rig.tick()
    rig.tick()
    assert len(rig.transitions) == 1
    for _ in range(4):  # the robot's JointState stops: 20 and 40 ms old are used, 60 and 80 ms skip the step
        out = rig.tick(sense=False)
    assert rig.bridge.stats.stale == 2 and len(rig.transitions) == 3
    assert out.request is None and out.command.tolist() == [0.0]
    rig.tick()
    rig.tick()
    assert rig.bridge.stats.dropped == 1 and len(rig.transitions) == 4  # the step under way at the gap is lost
    assert [t.step for t in rig.transitions] == [0, 1, 2, 3]  # the same episode goes on


# ---- rewards, episode ends, resets ---------------------------------------------------------------------------
def test_episode_ends_by_termination_and_time_limit():
    rig = Rig()
    for _ in range(6):
        rig.tick()
    assert [t.truncated for t in rig.transitions] == [False, False, False, False, True]  # max_steps 5
    assert rig.episodes[0].length == 5 and rig.episodes[0].true_return == 5.0
    rig.state[1] = 0.5  # the pole falls
    rig.tick()
    assert rig.transitions[-1].terminated and rig.transitions[-1].episode_id == 1
    assert rig.transitions[-1].obs[1] == 0.0 and rig.transitions[-1].next_obs[1] == 0.5


def test_end_topic_reset_service_and_delayed_reward():
    data = config(
        episode={"termination": None, "end_topic": "/done", "reset_service": "/reset", "max_steps": 100},
        reward={"delay": 3},
    )
    rig = Rig(data)
    rig.bridge.on_learner()
    rig.sense()
    out = rig.take(rig.bridge.tick())
    assert out.reset and out.request is None  # a reset first
    rig.tick()  # no answer yet: hold
    rig.take(rig.bridge.on_reset_done(True, "ok"))
    rig.tick()  # stamped as the answer came: not after it
    for _ in range(5):  # the first begins the episode
        rig.tick()
    rig.bridge.on_end(True)
    rig.tick()
    ts = rig.transitions
    assert [t.reward for t in ts] == [0.0, 0.0, 3.0, 0.0, 2.0]  # paid every 3 steps and at the episode's end
    assert [t.true_reward for t in ts] == [1.0] * 5
    assert ts[-1].terminated and rig.resets == 2 and rig.bridge.phase == "resetting"
    assert rig.episodes[-1].delayed_return == 5.0


def test_reset_timeout_asks_again():
    rig = Rig(config(episode={"reset_service": "/reset", "reset_timeout": 0.1}))
    rig.tick()
    for _ in range(6):
        rig.tick()
    assert rig.resets == 2 and rig.bridge.stats.reset_failures == 1


# ---- the run: budget, evaluations, the delivery protocol -----------------------------------------------------
def test_budget_evaluation_round_on_the_robot_and_done():
    """The final round waits, the robot held, until the learner's position names the policy of its last update
    (every transition consumed, no update due); its requests ask the actor for that version."""
    rig = Rig(total_steps=4, eval_interval=0, eval_episodes=2, warmup_steps=2)
    outs = [rig.tick() for _ in range(5)]
    assert [o.request.warmup for o in outs[:4]] == [True, True, False, False]
    assert len(rig.transitions) == 4 and outs[4].request is None
    b = rig.bridge
    b.on_position(3, 7)  # not every transition consumed yet
    b.on_position(4, 0)  # all consumed, updates still due
    held = [rig.tick() for _ in range(3)]
    assert all(o.request is None and o.command is not None and o.command[0] == 0.0 for o in held)
    assert b.phase == "paused" and b.pause_reason == FINAL_WAIT and b.min_policy_version == 0
    b.on_position(4, 7)
    assert b.final_version == 7 and b.min_policy_version == 7
    evaluation, done, requests = None, False, 0
    for _ in range(12):  # two evaluation episodes of 5 steps (max_steps), deterministic, no transitions
        out = rig.tick(version=7)
        assert out.request is None or out.request.evaluation
        requests += out.request is not None
        evaluation = evaluation or out.evaluation
        done = done or out.done
    assert len(rig.transitions) == 4 and done and requests == 10
    assert evaluation.env_step == 4 and evaluation.returns == [5.0, 5.0] and evaluation.policy_version == 7
    assert b.sender.eval_log[4] is evaluation


def test_bridge_is_a_link_sender_and_resends_on_nack():
    rig = Rig()
    for _ in range(6):
        rig.tick()
    assert [t.seq for t in rig.transitions] == [0, 1, 2, 3, 4]
    out = rig.bridge.sender.on_ack(1, 2, -1, -1, nack=True, done=False, stepping=True)  # the learner lacks 2..
    assert "re-sending 3" in out.note
    assert [t.seq for t in rig.bridge.sender.burst()] == [2, 3, 4]
    rig.bridge.sender.on_ack(1, 5, 4, -1, nack=False, done=False, stepping=True)
    assert not rig.bridge.sender.log  # durable up to 4: forgotten


def test_requests_and_transitions_carry_the_observations_stamp():
    """The header of each request and of the transition from it is the stamp of its observation (the robot's
    JointState stamp, not the time the bridge received it or ticked), in nanoseconds."""
    from dac_ros.types import Header

    rig = Rig()
    stamps = [100.25, 100.27, 100.29]
    requests = []
    for s in stamps:
        rig.bridge.on_learner()
        rig.t = s + 0.003  # received 3 ms after it was taken
        rig.sense(stamp=s)
        rig.t += 0.004  # the tick, within max_age
        out = rig.take(rig.bridge.tick())
        requests.append(out.request)
        rig.t += 0.001
        rig.take(rig.bridge.on_action(out.request.seq, [0.5], 3))
    assert [r.header for r in requests] == [Header(round(s * 1e9)) for s in stamps]
    assert [t.header for t in rig.transitions] == [Header(round(s * 1e9)) for s in stamps[:2]]


# ---- checkpoint and resume -----------------------------------------------------------------------------------
def test_checkpoint_restore_continues_the_seqs_and_re_sends_the_log(tmp_path):
    """A stop writes the bridge's checkpoint; a new Bridge with the same actor resumes from it: its seqs go on, the
    episode cut by the stop is not resumed (a new one, not marked ended), and the log the learner has not
    checkpointed is re-sent from the learner's position, before the new transitions."""
    import json

    rig = Rig(checkpoint_dir=str(tmp_path), checkpoint_interval=3)
    for _ in range(8):  # 7 transitions: episode 0 (5 steps, truncated), episode 1 steps 0, 1
        rig.tick()
    assert [t.seq for t in rig.transitions] == list(range(7))
    assert (tmp_path / "bridge_robot0.json").exists()  # every 3 steps
    rig.bridge.sender.on_ack(1, 7, 2, -1, nack=False, done=False, stepping=True)  # durable up to seq 2
    assert rig.bridge.stop() == f"stopped: checkpoint at step 7 in {tmp_path / 'bridge_robot0.json'}"
    state = json.loads((tmp_path / "bridge_robot0.json").read_text())
    assert [d["seq"] for d in state["log"]] == [3, 4, 5, 6] and state["episode_id"] == 2

    again = Rig(checkpoint_dir=str(tmp_path), checkpoint_interval=3)
    b = again.bridge
    assert "resumed from" in b.resumed and b.transition_seq == b.env_step == 7 and list(b.sender.log) == [3, 4, 5, 6]
    assert b.request_seq >= state["request_limit"]  # past every request of the earlier bridge (the actor's cache)
    b.on_learner()
    again.sense()
    assert again.take(b.tick()).request is None  # waits for the learner's position of this actor
    b.sender.on_ack(2, 5, 2, -1, nack=False, done=False, stepping=True)  # a learner that lacks 5 and 6
    for _ in range(4):
        again.tick()
    assert again.transitions == []  # queued behind the re-send
    sent = [t.seq for t in b.sender.burst()]
    assert sent == [5, 6, 7, 8, 9]  # the log from the learner's position, then the new ones in order
    new = [b.sender.log[s] for s in (7, 8, 9)]
    assert [(t.episode_id, t.step) for t in new] == [(2, 0), (2, 1), (2, 2)]  # a new episode
    assert not b.sender.log[6].terminated and not b.sender.log[6].truncated  # the cut one is not marked ended


def test_restart_after_a_kill_numbers_on_from_the_learners_position(tmp_path):
    """A kill leaves a checkpoint older than what the learner holds: the restarted bridge does not number new
    transitions below the learner's position (the learner would refuse them as duplicates)."""
    rig = Rig(checkpoint_dir=str(tmp_path), checkpoint_interval=4)
    for _ in range(7):  # 6 transitions, a checkpoint at 4; killed: no stop()
        rig.tick()
    again = Rig(checkpoint_dir=str(tmp_path), checkpoint_interval=4)
    b = again.bridge
    assert b.transition_seq == 4
    b.sender.on_ack(1, 6, 3, -1, nack=False, done=False, stepping=True)  # the learner has up to seq 5
    notes = []
    for _ in range(3):
        notes += [n for n, _ in again.tick().notes]
    assert [t.seq for t in again.transitions] == [6, 7] and b.env_step == 8
    assert any("numbering on from seq 6" in n for n in notes), notes


@pytest.mark.parametrize(
    "text,why",
    [
        ("{not json", "JSONDecodeError"),
        ('{"actor_id": "robot1", "task": "InvertedPendulum-v5"}', "the checkpoint of actor 'robot1' on"),
        ('{"actor_id": "robot0", "task": "InvertedPendulum-v5"}', "KeyError('env_step')"),
    ],
)
def test_a_bad_checkpoint_is_one_error_naming_the_file(tmp_path, text, why):
    path = tmp_path / "bridge_robot0.json"
    path.write_text(text)
    with pytest.raises(ValueError) as e:
        Rig(checkpoint_dir=str(tmp_path))
    assert str(e.value).startswith(f"{path}: cannot resume the robot bridge from it (") and why in str(e.value)


def test_periodic_checkpoints_in_the_background(tmp_path):
    """The node's bridge writes its periodic checkpoints from a thread (no stall of the control loop); a stop
    waits for it and writes the last one itself."""
    import json

    rig = Rig(checkpoint_dir=str(tmp_path), checkpoint_interval=2, background=True)
    for _ in range(6):
        rig.tick()
    rig.bridge.join_writer()
    assert json.loads((tmp_path / "bridge_robot0.json").read_text())["env_step"] in (2, 4, 5)
    rig.tick()
    assert rig.bridge.stop().startswith("stopped: checkpoint at step 6")
    assert rig.bridge.writer is None and json.loads((tmp_path / "bridge_robot0.json").read_text())["env_step"] == 6


def test_no_checkpoint_dir_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rig = Rig()
    for _ in range(4):
        rig.tick()
    assert rig.bridge.stop() == "" and list(tmp_path.iterdir()) == []
