"""The robot bridge node: a robot's standard topics in, the learner's transitions and the actor's observations
out, the actor's actions to the robot's controller, as one YAML declares (docs/robot.md). Transport only: the
control step, the safety rules and the delivery protocol are `dac_ros.robot.Bridge` (pure logic, tested without
DDS); the messages are converted in `dac_ros.ros.robot_io`.

Usage (after `bash scripts/setup.sh && source scripts/env.sh`; with an actor, a learner and a robot running):
    ros2 run sim_node robot_bridge --ros-args -p robot:=robot.yaml -p task:=InvertedPendulum-v5 -p mode:=free
A bad YAML, an unknown joint name in the first JointState, or a declared topic of another message type is one
[FATAL] line and exit code 2, before any command goes to the robot. With `checkpoint_dir`, the bridge checkpoints to
`<checkpoint_dir>/bridge_<actor_id>.json` and a restart resumes from it (a bad file: one [FATAL] line naming it, exit
code 2).
"""

from __future__ import annotations

import os
import sys
import time

from dac_msgs.msg import Action, EpisodeResult, EvaluationResult, Observation, Status, TrainerAck, Transition

from dac_ros.robot import RobotConfig, load_config
from dac_ros.robot.assembly import BridgeInputError
from dac_ros.robot.bridge import Bridge, Step
from dac_ros.ros import topics
from dac_ros.ros.convert import episode_to_msg, evaluation_to_msg, np32, request_to_msg, status_msg, transition_to_msg
from dac_ros.ros.node_main import DacNode
from dac_ros.ros.node_main import main as node_main
from dac_ros.ros.robot_io import RobotIO, type_problem

SETTINGS = ["mode", "actor_id", "run_id", "status_period", "exit_on_done", "transition_readers"]
POLLS_PER_PERIOD = 4
"""The deadline and the re-sends are checked this many times per control period."""
WATCHDOG_PERIODS = 1.5
"""With `tick_on`, the timer steps only when that topic has been silent for this many control periods."""
STATS_EVERY = 30.0
"""Seconds between the bridge's statistics lines."""
TIMING_ENV = "DAC_ROBOT_TIMING"
"""A CSV path: at the end the bridge writes each request's tick, publish and answer times there (a measurement)."""


class RobotBridgeNode(DacNode):
    def __init__(self, cfg: RobotConfig):
        super().__init__("bridge", SETTINGS)
        p, run = self.params, self.params.run
        if run.task != cfg.task:
            raise ValueError(f"parameter task: {run.task}, the robot config {cfg.path} is for {cfg.task}")
        if p["mode"] != "free":
            raise ValueError(
                "parameter mode: the robot bridge runs free-running only (mode:=free); a robot does not "
                "wait for the learner"
            )
        self.cfg = cfg
        self.actor_id = p["actor_id"]
        self.bridge = Bridge(
            cfg,
            run.total_steps,
            p.algo.warmup_steps,
            run.reward_delay,
            run.eval_interval,
            run.eval_episodes,
            self.actor_id,
            run.algorithm,
            run.seed,
            now=self.clock,
            checkpoint_dir=run.checkpoint_dir,
            checkpoint_interval=run.checkpoint_interval,
            background=True,
        )
        self.io = RobotIO(self, cfg, self.bridge, self.on_input_error, self.on_estop, self.on_reset, self.on_tick)
        self.ticked_at = time.monotonic()
        self.obs_pub = self.create_publisher(Observation, topics.OBSERVATION, topics.STEP_QOS)
        self.transition_pub = self.create_publisher(Transition, topics.TRANSITIONS, topics.TRANSITIONS_QOS)
        self.episode_pub = self.create_publisher(EpisodeResult, topics.EPISODES, topics.RESULTS_QOS)
        self.evaluation_pub = self.create_publisher(EvaluationResult, topics.EVALUATIONS, topics.RESULTS_QOS)
        self.action_sub = self.create_subscription(Action, topics.ACTION, self.on_action, topics.STEP_QOS)
        self.ack_sub = self.create_subscription(TrainerAck, topics.TRAINER_ACK, self.on_ack, topics.ACK_QOS)
        self.create_subscription(Status, topics.STATUS, self.on_status, topics.STATUS_SUB_QOS)
        self.create_timer(cfg.period, self.on_timer)
        self.create_timer(cfg.period / POLLS_PER_PERIOD, self.on_poll)
        self.stats_at = time.monotonic()
        self.started = False
        self.set_state("waiting")
        self.get_logger().info(
            f"robot {cfg.path}: {cfg.rate_hz:g} Hz"
            f"{f' (a step on each {cfg.tick_on} message)' if cfg.tick_on else ''}, "
            f"observation {cfg.observation.size} values "
            f"from {', '.join(cfg.observation.topics)}, commands on {cfg.action.topic} "
            f"({', '.join(cfg.action.joints)}), hold {cfg.action.hold}; {run.total_steps} steps"
        )
        if self.bridge.resumed:
            self.get_logger().info(self.bridge.resumed)

    def clock(self) -> float:
        """The ROS clock in seconds (the clock of the robot's stamps)."""
        return self.get_clock().now().nanoseconds * 1e-9

    # ---- Status ---------------------------------------------------------------------------------------
    def status(self) -> Status:
        return status_msg(self.get_name(), self.state, self.counters, env_step=self.bridge.env_step, run_id=self.run_id)

    def step_state(self) -> str:
        b = self.bridge
        if b.phase == "done":
            return "done"
        if b.phase in ("paused", "waiting", "resetting"):
            return "paused" if b.phase == "paused" and b.pause_reason.startswith(("e-stop", "nothing")) else b.phase
        if b.eval_label is not None:
            return "evaluating"
        return "warmup" if b.env_step < b.warmup_steps else "training"

    # ---- what the bridge decides ----------------------------------------------------------------------
    def apply(self, out: Step) -> None:
        if out.command is not None:
            self.io.command(out.command)
        if out.request is not None:
            self.obs_pub.publish(request_to_msg(out.request, self.actor_id, self.bridge.min_policy_version))
            self.bridge.published(out.request.seq)
        for t in out.publish:
            self.transition_pub.publish(transition_to_msg(t))
            self.started = True
        for e in out.again:
            self.evaluation_pub.publish(evaluation_to_msg(e))
        if out.episode is not None:
            self.episode_pub.publish(episode_to_msg(out.episode))
        if out.evaluation is not None:
            e = out.evaluation
            self.evaluation_pub.publish(evaluation_to_msg(e))
            self.get_logger().info(
                f"evaluation at step {e.env_step} (policy v{e.policy_version}): return "
                f"{e.mean_return:.1f} +- {e.std_return:.1f} over {len(e.returns)} episodes"
            )
        if out.reset:
            self.io.reset()
        for text, warning in out.notes:
            self.note(text, warning)
        if out.done:
            self.on_done()
        elif self.state != "done":
            self.set_state(self.step_state())

    def note(self, text: str, warning: bool) -> None:
        if warning:  # two call sites: rclpy refuses one call site with two severities
            self.get_logger().warning(text)
        else:
            self.get_logger().info(text)

    def peers_ready(self) -> bool:
        """As the sim's: counted on this node's own matched readers and writers."""
        actor = self.obs_pub.get_subscription_count() > 0 and self.action_sub.get_publisher_count() > 0
        learner = (
            self.transition_pub.get_subscription_count() >= self.params["transition_readers"]
            and self.ack_sub.get_publisher_count() > 0
        )
        return actor and learner

    def on_timer(self) -> None:
        if not self.cfg.tick_on or time.monotonic() - self.ticked_at > WATCHDOG_PERIODS * self.cfg.period:
            self.on_tick()

    def on_tick(self) -> None:
        self.ticked_at = time.monotonic()
        if self.finished:
            return
        if not self.started:
            problem = type_problem(self, self.cfg)
            if problem:
                return self.fatal(problem, 2)
        try:
            self.apply(self.bridge.tick(self.peers_ready()))
        except BridgeInputError as e:
            self.on_input_error(e)
        now = time.monotonic()
        if now - self.stats_at > STATS_EVERY and self.state != "done":
            self.stats_at = now
            self.get_logger().info(f"bridge: {self.bridge.stats.line()}")

    def on_poll(self) -> None:
        if self.finished:
            return
        self.apply(self.bridge.poll())
        for t in self.bridge.sender.burst():  # re-sends the learner asked for
            self.transition_pub.publish(transition_to_msg(t))

    def on_input_error(self, e: Exception) -> None:
        """A message the config cannot use: before the first transition it stops the bridge (exit 2, the robot
        held); later the robot is held for this step and the message is counted and dropped."""
        if not isinstance(e, BridgeInputError):
            raise e
        if self.finished:
            return
        self.io.command(self.bridge.limiter.hold())
        if not self.started:
            return self.fatal(str(e), 2)
        self.bridge.drop("bad input")
        self.reject("shape", str(e))

    def on_estop(self, engaged: bool) -> None:
        self.apply(self.bridge.on_estop(engaged))

    def on_reset(self, ok: bool, message: str) -> None:
        self.apply(self.bridge.on_reset_done(ok, message))

    # ---- the actor and the learner --------------------------------------------------------------------
    def on_action(self, msg: Action) -> None:
        if msg.actor_id != self.actor_id:
            return
        self.counters.received += 1
        self.counters.accepted += 1
        self.apply(self.bridge.on_action(msg.seq, np32(msg.action), msg.policy_version))

    def on_ack(self, msg: TrainerAck) -> None:
        if msg.actor_id != self.actor_id or msg.run_id != self.run_id:
            return
        self.bridge.on_learner()
        done = self.state == "done"
        sent_all = done or self.bridge.awaiting_final_policy()  # no new transition will show a restarted learner a gap
        out = self.bridge.sender.on_ack(
            msg.incarnation, msg.next_seq, msg.durable_seq, msg.durable_eval_step, msg.nack, sent_all, not sent_all
        )
        if out.ignored:
            return
        self.bridge.on_position(msg.env_step, msg.policy_version)
        for e in out.evaluations:
            self.evaluation_pub.publish(evaluation_to_msg(e))
        if out.note:
            self.note(out.note, out.warning)
        if done:
            self.maybe_exit()

    def on_status(self, msg: Status) -> None:
        if msg.run_id != self.run_id or msg.incarnation <= 0:
            return  # a learner's Status only
        learner_done = msg.state == "done"
        self.bridge.on_learner(done=learner_done)
        self.bridge.sender.learner_status(msg.incarnation, learner_done, self.state == "done")
        if learner_done and self.state == "done":
            self.maybe_exit()

    # ---- the end --------------------------------------------------------------------------------------
    def on_done(self) -> None:
        if self.state == "done":
            return
        self.set_state("done")
        self.bridge.sender.finished()
        self.get_logger().info(f"bridge done: {self.bridge.stats.line()}")
        self.write_timing()
        self.maybe_exit()

    def write_timing(self) -> None:
        """$DAC_ROBOT_TIMING, if set: one CSV row per request (docs/robot.md, "Where the answer's time goes")."""
        path = os.environ.get(TIMING_ENV)
        if not path:
            return
        try:
            with open(path, "w") as f:
                f.write("seq,tick,published,answered\n")
                for seq, tick, published, answered in self.bridge.stats.timing:
                    f.write(f"{seq},{tick:.6f},{published:.6f},{answered:.6f}\n")
        except OSError as e:
            self.get_logger().warning(f"{TIMING_ENV} {path}: {e}")

    def maybe_exit(self) -> None:
        if self.state != "done" or not self.params["exit_on_done"] or self.finished:
            return
        if self.bridge.sender.holding:
            return  # the learner may still ask for what the log holds
        self.wait_for_all_acked([self.transition_pub, self.evaluation_pub, self.status_pub], 5.0)
        self.finish(0)

    def close(self) -> None:
        """Hold the robot on the way out (a stop or the end); on a stop, the bridge's checkpoint."""
        try:
            self.io.command(self.bridge.limiter.hold())
        except Exception:
            pass
        try:
            line = self.bridge.stop()
        except OSError as e:
            self.get_logger().error(f"the bridge's checkpoint was not written: {e}")
        else:
            if line:
                self.get_logger().info(line)
        super().close()


def split_robot_arg(argv: list[str]) -> tuple[str | None, list[str]]:
    """(the `-p robot:=PATH` value, the arguments without it): the node's own parameter, read before the
    project's parameter checks (which know only the run's parameters)."""
    out, robot, i = [], None, 0
    while i < len(argv):
        if argv[i] in ("-p", "--param") and i + 1 < len(argv) and argv[i + 1].startswith("robot:="):
            robot = argv[i + 1].split(":=", 1)[1]
            i += 2
            continue
        out.append(argv[i])
        i += 1
    return robot, out


def main(args: list[str] | None = None) -> int:
    argv = list(sys.argv if args is None else args)
    robot, rest = split_robot_arg(argv)
    if any(a in ("-h", "--help") for a in rest[1:]):
        print(
            "robot_bridge: the robot bridge node (docs/robot.md); -p robot:=<robot.yaml> names its YAML; the other "
            "parameters are the run's (as sim_node --help lists them)."
        )
    elif robot is None:
        print(
            "[FATAL] robot_bridge: parameter robot: missing; give -p robot:=<robot.yaml> (docs/robot.md)",
            file=sys.stderr,
            flush=True,
        )
        return 2
    else:
        try:
            cfg = load_config(robot)
        except ValueError as e:
            print(f"[FATAL] {e}", file=sys.stderr, flush=True)
            return 2

    def factory():
        return RobotBridgeNode(cfg)

    factory.__module__ = __name__
    return node_main(factory, rest)


if __name__ == "__main__":
    sys.exit(main())
