"""The one config schema: field ranges checked by the dataclasses, the one string-to-type converter, the
dac-train flags generated from RunConfig, and the defaults the CLI, RunConfig and the ROS parameters share."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import pytest

from dac_ros.config import (
    CONFIGS,
    RERUN_PARAMS,
    DACConfig,
    RerunConfig,
    RunConfig,
    SACConfig,
    config_for,
    parse_overrides,
)
from dac_ros.fields import Range, check_field, convert, field_docs
from dac_ros.run import cli as train_cli
from dac_ros.tasks import TASKS, TEST_TASKS

TASK = "InvertedPendulum-v5"


# ---- validation in the dataclasses ---------------------------------------------------------------------
@pytest.mark.parametrize(
    "build, words",
    [
        (lambda: config_for("dac", "Hopper-v5", {"lr": 5}), "DACConfig.lr: 5.0 is out of range (0.0, 1.0]"),
        (lambda: config_for("sac", TASK, {"gamma": math.nan}), "SACConfig.gamma: nan is out of range [0.0, 1.0]"),
        (lambda: config_for("sac", TASK, {"batch_size": 0}), "SACConfig.batch_size: 0 is out of range [1, inf]"),
        (lambda: config_for("sac", TASK, {"warmup_steps": -1}), "SACConfig.warmup_steps: -1 is out of range [0, inf]"),
        (lambda: config_for("dac", TASK, {"M": 0.0}), "DACConfig.M: 0.0 is out of range (0.0, inf]"),
        (lambda: config_for("gail", TASK, {"policy_optimizer": "sgd"}), "'sgd' is not one of trpo, ppo"),
        (
            lambda: config_for("sac", TASK, {"device": "gpu"}),
            "SACConfig.device: 'gpu' is not auto, cpu, cuda or cuda:N",
        ),
        (lambda: config_for("sac", TASK, {"hidden": (64, 0)}), "[64, 0] is not a non-empty list of positive integers"),
        (lambda: config_for("sac", TASK, {"autotune_entropy": 1}), "SACConfig.autotune_entropy: 1 is not a bool"),
        (lambda: config_for("sac", TASK, {"no_such": 1}), "SACConfig has no field(s) ['no_such']"),
        (lambda: RunConfig(seed=-1), "RunConfig.seed: -1 is out of range [0, 2147483647]"),
        (lambda: RunConfig(total_steps=0), "RunConfig.total_steps: 0 is out of range [1, inf]"),
        (lambda: RunConfig(task="Nope-v0"), "RunConfig.task: unknown task 'Nope-v0'; known tasks: Hopper-v5"),
        (lambda: RunConfig(algorithm="ppo9"), "RunConfig.algorithm: unknown algorithm 'ppo9'; known: d"),
        (lambda: RunConfig(algo={"lr": 5}), "DACConfig.lr: 5.0 is out of range"),
        (lambda: RerunConfig(grpc_port=70000), "RerunConfig.grpc_port: 70000 is out of range [1, 65535]"),
    ],
)
def test_out_of_range_values_are_refused_naming_field_value_and_range(build, words):
    with pytest.raises(ValueError) as e:
        build()
    assert words in str(e.value)


def test_validation_converts_to_the_field_type():
    cfg = config_for("sac", TASK, {"lr": 1, "hidden": [64, 64]})
    assert cfg.lr == 1.0 and isinstance(cfg.lr, float) and cfg.hidden == (64, 64)
    cfg = SACConfig(device="cuda:1")
    assert cfg.device == "cuda:1"


def test_table1_lives_only_in_tasks():
    with pytest.raises(TypeError, match="'alpha', 'mu', and 'M'"):
        DACConfig()  # no task, no Table 1 values
    for name, spec in {**TASKS, **TEST_TASKS}.items():
        for cfg in (DACConfig.for_task(name), config_for("dac", name)):
            assert (cfg.alpha, cfg.mu, cfg.M, cfg.batch_size) == (spec.alpha, spec.mu, spec.M, spec.batch_size)
    assert DACConfig.for_task("Ant-v5", mu=3.0).mu == 3.0
    assert config_for("sac", "Humanoid-v5").batch_size == TASKS["Humanoid-v5"].batch_size
    assert config_for("gail", "Ant-v5").batch_size == 64  # on-policy: a minibatch, not Table 1's batch


def test_registries_agree_and_config_does_not_import_the_algorithms():
    from dac_ros.algos import ALGORITHMS

    assert {name: algo.config_cls for name, algo in ALGORITHMS.items()} == CONFIGS
    code = "import sys, dac_ros.config; assert not [m for m in sys.modules if m.startswith('dac_ros.algos')]"
    subprocess.run([sys.executable, "-c", code], check=True)


# ---- the converter -------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "value, annotation, expected",
    [
        ("1e-3", float, 1e-3),
        (" 7 ", int, 7),
        ("100_000", int, 100_000),
        ("yes", bool, True),
        ("Off", bool, False),
        ("64,64", tuple[int, ...], (64, 64)),
        ("[32, 16]", tuple[int, ...], (32, 16)),
        ("(8,)", tuple[int, ...], (8,)),
        ("", float | None, None),
        ("none", float | None, None),
        ("2", float | None, 2.0),
        ("a=b", str, "a=b"),
        (3, float, 3.0),
        (True, bool, True),
        ([4, 4], tuple[int, ...], (4, 4)),
        (None, float | None, None),
    ],
)
def test_convert_parses_strings_and_checks_typed_values(value, annotation, expected):
    out = convert(value, annotation)
    assert out == expected and type(out) is type(expected)


@pytest.mark.parametrize(
    "value, annotation, words",
    [
        ("abc", float, "cannot read 'abc' as float"),
        ("1.5", int, "cannot read '1.5' as int"),
        ("maybe", bool, "cannot read 'maybe' as bool"),
        ("64,x", tuple[int, ...], "cannot read '64,x' as tuple[int, ...]"),
        ("", tuple[int, ...], "[] is not a non-empty list of positive integers"),
        (1, bool, "1 is not a bool"),
        (True, int, "True is not an integer"),
        (2.0, int, "2.0 is not an integer"),
        (3, str, "3 is not a string"),
    ],
)
def test_convert_refuses_what_it_cannot_read(value, annotation, words):
    with pytest.raises(ValueError) as e:
        convert(value, annotation)
    assert words in str(e.value)


def test_range_membership_and_text():
    assert str(Range(0.0, 1.0, low_open=True)) == "(0.0, 1.0]" and str(Range(1)) == "[1, inf]"
    assert 1.0 in Range(0.0, 1.0, low_open=True) and 0.0 not in Range(0.0, 1.0, low_open=True)
    assert math.inf not in Range(0.0) and 5 in Range(1)
    assert check_field(DACConfig, "lr", "0.5") == 0.5


def test_parse_overrides_from_strings():
    assert parse_overrides("dac", TASK, ["hidden=64,64", "use_kl_reward=false", "lr=1"]) == {
        "hidden": (64, 64),
        "use_kl_reward": False,
        "lr": 1.0,
    }
    with pytest.raises(ValueError, match="DACConfig has no field 'nope'"):
        parse_overrides("dac", TASK, ["nope=1"])
    with pytest.raises(ValueError, match="expected FIELD=VALUE"):
        parse_overrides("dac", TASK, ["lr"])


# ---- dac-train from the RunConfig fields ---------------------------------------------------------------
def test_cli_flags_and_defaults_are_runconfig_fields():
    parser = train_cli.build_parser()
    defaults, base, docs = parser.parse_args([]), RunConfig(), field_docs(RunConfig)
    names = [f.name for f in dataclasses.fields(RunConfig) if f.name != "algo"]
    for name in names:  # the output files default to the run's folder (filled in by main, as dac-launch does)
        assert getattr(defaults, name) == (None if name in train_cli.OUTPUTS else getattr(base, name)), name
    assert defaults.checkpoint_interval == 10_000 and defaults.total_steps == base.total_steps
    text = parser.format_help()
    for name in names:
        assert train_cli.flags(name)[-1] in text and docs[name].split("(")[0].strip()[:30] in text.replace("\n", " ")


def test_cli_keeps_the_existing_flag_spellings():
    argv = [
        "--task",
        TASK,
        "--algorithm",
        "sac",
        "--seed",
        "3",
        "--steps",
        "500",
        "--reward-delay",
        "1",
        "--demos",
        "d.npz",
        "--demo-trajectories",
        "2",
        "--eval-interval",
        "100",
        "--eval-episodes",
        "1",
        "--results",
        "r.csv",
        "--checkpoint-dir",
        "ck",
        "--checkpoint-interval",
        "50",
        "--threads",
        "1",
        "--set",
        "warmup_steps=10",
        "hidden=16,16",
    ]
    args = train_cli.build_parser().parse_args(argv)
    run = train_cli.run_config(args)
    assert run == RunConfig(
        task=TASK,
        algorithm="sac",
        seed=3,
        total_steps=500,
        reward_delay=1,
        demos="d.npz",
        demo_trajectories=2,
        eval_interval=100,
        eval_episodes=1,
        results="r.csv",
        checkpoint_dir="ck",
        checkpoint_interval=50,
        algo={"warmup_steps": 10, "hidden": (16, 16)},
    )
    assert args.threads == 1
    assert train_cli.build_parser().parse_args(["--total-steps", "9"]).total_steps == 9


def test_cli_compile_switch_sets_the_algorithm_config():
    def algo(*argv: str) -> dict:
        return train_cli.run_config(train_cli.build_parser().parse_args(["--task", TASK, *argv])).algo

    assert algo() == {}  # the config's own default
    assert algo("--compile") == {"compile": True}
    assert algo("--no-compile") == {"compile": False}
    assert algo("--set", "warmup_steps=10", "--compile") == {"warmup_steps": 10, "compile": True}
    assert config_for("dac", TASK, algo("--compile")).compile is True
    assert config_for("dac", TASK, algo("--no-compile")).compile is False


def test_compile_is_on_by_default_for_the_off_policy_updates_and_dac_compile_sets_the_default(monkeypatch):
    monkeypatch.delenv("DAC_COMPILE", raising=False)
    assert [config_for(a, TASK).compile for a in ("dac", "sac", "ddpgfd", "gail", "pofd", "pofd_bc")] == [
        True,
        True,
        True,
        False,
        False,
        False,
    ]  # the on-policy updates have no one-graph form
    monkeypatch.setenv("DAC_COMPILE", "0")
    assert config_for("dac", TASK).compile is False
    assert config_for("dac", TASK, {"compile": True}).compile is True  # an explicit setting wins
    monkeypatch.setenv("DAC_COMPILE", "fast")
    with pytest.raises(ValueError, match="DAC_COMPILE='fast': expected 0 or 1"):
        config_for("sac", TASK)


def test_cli_refuses_out_of_range_values_with_exit_code_2(capsys):
    assert train_cli.main(["--task", TASK, "--set", "lr=5"]) == 2
    err = capsys.readouterr().err
    assert "dac-train: --set: DACConfig.lr: 5.0 is out of range (0.0, 1.0]" in err
    with pytest.raises(SystemExit) as e:
        train_cli.main(["--seed", "-1"])
    assert e.value.code == 2
    assert "argument --seed: -1 is out of range [0, 2147483647]" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        train_cli.main(["--task", "Nope-v0"])
    assert e.value.code == 2 and "unknown task 'Nope-v0'" in capsys.readouterr().err


def test_dac_train_entry_point_is_the_cli():
    import tomllib
    from pathlib import Path

    project = tomllib.loads((Path(__file__).resolve().parent.parent / "pyproject.toml").read_text())
    assert project["project"]["scripts"]["dac-train"] == "dac_ros.run.cli:main"


# ---- the ROS side reads the same fields ------------------------------------------------------------------
def test_ros_parameters_come_from_the_fields(domain_id):
    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from dac_ros.ros.params import NODE_SPECS, RERUN, RUNTIME, NodeParameters, NodeSettings, ParameterError

    assert RERUN == list(RERUN_PARAMS) and RERUN[:2] == ["rerun", "rerun_dir"]
    assert "done_timeout" not in NODE_SPECS and "done_timeout" not in RUNTIME
    assert RUNTIME == {"status_period", "action_timeout", "ack_timeout", "rate_hz", "replay_ratio", "demo_idle_timeout"}
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    try:
        node = Node("config_probe", context=ctx)
        params = NodeParameters(node, ["mode", "status_period", *RERUN])
        base = RunConfig()
        for f in dataclasses.fields(RunConfig):
            if f.name != "algo":
                assert params[f.name] == getattr(base, f.name), f.name
        assert dataclasses.replace(params.run, algo={}) == base and params["checkpoint_interval"] == 10_000
        assert params.algo == config_for(base.algorithm, base.task)
        assert params["mode"] == NodeSettings().mode and params.rerun == RerunConfig()
        assert params["rerun_learner_every"] == RerunConfig().learner_every and params["rerun_flush_s"] is None
        node.destroy_node()

        bad = Node("config_probe_bad", context=ctx, parameter_overrides=[Parameter("lr", value=5.0)])
        with pytest.raises(ParameterError, match=r"parameter lr: 5.0 is out of range \(0.0, 1.0\]"):
            NodeParameters(bad, [])
        bad.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)


def test_rerun_config_from_parameters_and_environment():
    cfg = RerunConfig.from_params(
        {"rerun": "none", "rerun_dir": "", "rerun_flush_s": "2", "rerun_grpc_port": 9877, "task": "ignored"}
    )
    assert cfg == RerunConfig(sink="none", flush_s=2.0, grpc_port=9877)
    with pytest.raises(ValueError, match="parameter rerun_web_port: cannot read 'x' as int"):
        RerunConfig.from_params({"rerun_web_port": "x"})
    assert RerunConfig().resolved({}) == RerunConfig(sink="rrd", out_dir="runs")
    env = {"DAC_RERUN": "serve", "DAC_RERUN_DIR": "/tmp/r"}
    assert RerunConfig(out_dir="here").resolved(env) == RerunConfig(sink="serve", out_dir="here")


def test_launcher_reads_the_rerun_dir_parameter_from_rerun_config(tmp_path):
    from dac_ros.ros import launch

    run = tmp_path / "r1"
    launcher = launch.Launcher([f"output:={run}", "run_id:=r1", "task:=" + TASK])
    assert launcher.params["rerun_dir"] == str(tmp_path) and launcher.rerun.out_dir == str(tmp_path)
    with pytest.raises(ValueError, match="parameter rerun_grpc_port"):
        launch.Launcher([f"output:={run}", "run_id:=r1", "rerun_grpc_port:=abc"])
