"""Tasks of the user's own (docs/tasks.md): `--task package.module:callable` (or another Gymnasium id) with a YAML
of its hyperparameters, the fields it leaves out from the nearest Table 1 row; every bad entry point or YAML is one
line and exit code 2, before any folder is made. The entry points live in tests/user_envs.py."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest

from dac_ros.config import RunConfig, config_for, task_spec, user_task
from dac_ros.envs import env_spec, make_env
from dac_ros.run import cli as train_cli
from dac_ros.tasks import TABLE1_SIZES, TASK_CONFIG_ENV, TASK_FIELDS, TASKS, nearest_row

HERE = Path(__file__).parent


@pytest.fixture(autouse=True)
def user_envs_importable(monkeypatch):
    """tests/ on sys.path (user_envs importable) and $DAC_TASK_CONFIG restored after each test (dac-train sets it)."""
    monkeypatch.syspath_prepend(str(HERE))
    monkeypatch.setenv(TASK_CONFIG_ENV, "")  # (recorded, so that the undo removes what a test set)
    monkeypatch.delenv(TASK_CONFIG_ENV)


def yaml_file(tmp_path: Path, text: str, name: str = "task.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


# ---- the nearest-row rule ------------------------------------------------------------------------------
def test_table1_sizes_are_the_environments():
    assert list(TABLE1_SIZES) == list(TASKS)
    for task, (obs, act) in TABLE1_SIZES.items():
        assert env_spec(task).dims()[:2] == (obs, act), task


@pytest.mark.parametrize(
    "sizes, row",
    [
        ((3, 1), "Hopper-v5"),
        ((11, 3), "Hopper-v5"),
        ((8, 2), "Hopper-v5"),
        ((17, 6), "HalfCheetah-v5"),  # a tie with Walker2d-v5 goes to the row listed first
        ((27, 8), "HalfCheetah-v5"),
        ((105, 8), "Ant-v5"),
        ((376, 17), "Humanoid-v5"),
        ((0, 0), "Hopper-v5"),
    ],
)
def test_nearest_row_by_observation_and_action_size(sizes, row):
    assert nearest_row(*sizes) == row


# ---- the YAML's values and its defaults ------------------------------------------------------------------
def test_yaml_fields_override_and_the_rest_come_from_the_nearest_row(tmp_path, monkeypatch):
    path = yaml_file(tmp_path, "alpha: 0.25\nbatch_size: 64\nexpert_hidden: [32, 32]\n")
    monkeypatch.setenv(TASK_CONFIG_ENV, str(path))
    u = user_task("user_envs:point_mass")
    hopper = TASKS["Hopper-v5"]
    assert (u.row, u.obs_dim, u.act_dim, u.given) == ("Hopper-v5", 3, 1, ("alpha", "batch_size", "expert_hidden"))
    assert (u.spec.env_id, u.spec.alpha, u.spec.batch_size, u.spec.expert_hidden) == (
        "user_envs:point_mass",
        0.25,
        64,
        (32, 32),
    )
    for f in TASK_FIELDS:
        if f not in u.given:
            assert getattr(u.spec, f) == ("" if f == "bag" else getattr(hopper, f)), f  # a row's bag: never
    assert task_spec("user_envs:point_mass") == u.spec
    line = u.describe()
    assert "alpha, batch_size, expert_hidden from " + str(path) in line
    assert "the rest from Hopper-v5, the nearest Table 1 row by observation/action size" in line and "mu=100.0" in line
    cfg = config_for("dac", "user_envs:point_mass")  # the algorithm configs take Table 1's fields from the spec
    assert (cfg.alpha, cfg.mu, cfg.M, cfg.batch_size) == (0.25, hopper.mu, hopper.M, 64)
    assert RunConfig(task="user_envs:point_mass", algorithm="sac").task == "user_envs:point_mass"


def test_like_names_the_row(tmp_path, monkeypatch):
    monkeypatch.setenv(TASK_CONFIG_ENV, str(yaml_file(tmp_path, "like: Humanoid-v5\nmu: 2.0\n")))
    u = user_task("user_envs:point_mass_b")
    humanoid = TASKS["Humanoid-v5"]
    assert (u.row, u.reason, u.spec.mu) == ("Humanoid-v5", "named by like:", 2.0)
    assert (u.spec.alpha, u.spec.demo_trajectories, u.spec.rollout_steps) == (humanoid.alpha, 240, 5000)
    assert "the rest from Humanoid-v5, named by like:" in u.describe()


def test_yaml_beside_the_module_is_the_default(tmp_path, monkeypatch):
    (tmp_path / "my_task_mod.py").write_text(
        "from user_envs import PointMass\n\n\ndef make_env():\n    return PointMass()\n"
    )
    yaml_file(tmp_path, "alpha: 3.0\nmax_episode_steps: 7\n", "my_task_mod.yaml")
    monkeypatch.syspath_prepend(str(tmp_path))
    u = user_task("my_task_mod:make_env")
    assert (u.spec.alpha, u.config) == (3.0, str(tmp_path / "my_task_mod.yaml"))
    env = make_env("my_task_mod:make_env", reward_delay=1)
    env.reset(seed=0)
    steps = 0
    while True:
        steps += 1
        if any(env.step([0.0])[2:4]):
            break
    assert steps == 7  # the YAML's time limit


def test_no_yaml_takes_every_field_from_the_row_and_a_gymnasium_id_works():
    u = user_task("Swimmer-v5")  # a registered Gymnasium id outside TASKS: (8, 2), nearest Hopper-v5
    assert (u.row, u.given, u.config, u.spec.alpha) == ("Hopper-v5", (), "", TASKS["Hopper-v5"].alpha)
    assert "no task YAML" in u.describe()


def test_observations_are_flattened_and_a_limit_is_added():
    env = make_env("user_envs:Images", reward_delay=1)
    assert env.observation_space.shape == (6,) and env_spec("user_envs:Images").obs_dim == 6
    assert env.spec is None or env.spec.max_episode_steps is None
    limit = env
    while not hasattr(limit, "_max_episode_steps"):
        limit = limit.env
    assert limit._max_episode_steps == 1000  # tasks.DEFAULT_EPISODE_STEPS, where neither env nor YAML has one


# ---- dac-train ----------------------------------------------------------------------------------------
def test_dac_train_trains_a_user_task_and_writes_its_results(tmp_path, capsys):
    path = yaml_file(tmp_path, "alpha: 1.0\nmax_episode_steps: 50\n")
    out = tmp_path / "run"
    code = train_cli.main(
        [
            "--task",
            "user_envs:point_mass",
            "--task-config",
            str(path),
            "--algorithm",
            "sac",
            "--steps",
            "300",
            "--eval-interval",
            "150",
            "--eval-episodes",
            "2",
            "--no-compile",
            "--set",
            "hidden=[16,16]",
            "warmup_steps=100",
            "--output",
            str(out),
        ]
    )
    err = capsys.readouterr().err
    assert code == 0, err
    assert (
        f"dac-train: task user_envs:point_mass (observation 3, action 1): alpha from {path}; the rest from "
        f"Hopper-v5, the nearest Table 1 row"
    ) in err
    assert "not a MuJoCo environment, so no checkpoints" in err and not (out / "checkpoints").exists()
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert [int(r["env_step"]) for r in rows] == [150, 300]
    assert {r["task"] for r in rows} == {"user_envs:point_mass"}
    assert os.environ[TASK_CONFIG_ENV] == str(path)  # what the processes it starts would read


BAD_YAML = {
    "unknown field": ("alpah: 1.0\n", "field 'alpah': unknown field; fields: alpha, mu, M"),
    "env_id": ("env_id: Hopper-v5\n", "field 'env_id': unknown field (the task itself"),
    "out of range": ("alpha: -1\n", "field 'alpha': -1.0 is out of range [0.0, inf]"),
    "M zero": ("M: 0\n", "field 'M': 0.0 is out of range (0.0, inf]"),
    "not an integer": ("batch_size: 2.5\n", "field 'batch_size': 2.5 is not an integer"),
    "bool": ("demo_trajectories: true\n", "field 'demo_trajectories': True is not an integer"),
    "hidden": ("expert_hidden: [64, 0]\n", "field 'expert_hidden': [64, 0] is not a non-empty list of positive"),
    "like": ("like: Swimmer-v5\n", "field 'like': 'Swimmer-v5' is not one of Hopper-v5"),
    "kwargs": ("env_kwargs: [1, 2]\n", "field 'env_kwargs': [1, 2] is not a mapping"),
    "limit": ("max_episode_steps: 0\n", "field 'max_episode_steps': 0 is out of range [1, inf]"),
    "malformed": ("alpha: [1,\n", "not valid YAML"),
    "not a mapping": ("- alpha\n", "expected a mapping of field: value, got a list"),
}

BAD_TASKS = {
    "not importable": ("no_such_module_xyz:make_env", "module no_such_module_xyz is not importable (ModuleNotFound"),
    "no attribute": ("user_envs:nope", "user_envs has no attribute 'nope'"),
    "not callable": ("user_envs:NOT_CALLABLE", "user_envs.NOT_CALLABLE is a int, not callable"),
    "raises": ("user_envs:raises", "calling it raised RuntimeError: no robot here"),
    "not an env": ("user_envs:not_an_env", "it returned a dict, not a gymnasium.Env"),
    "discrete actions": ("user_envs:discrete_actions", "its action space is Discrete(3), not a gymnasium.spaces.Box"),
    "discrete observations": ("user_envs:discrete_observations", "its observation space is Discrete(5), not a"),
    "unbounded actions": ("user_envs:unbounded_actions", "its action bounds must be finite"),
    "malformed entry point": ("user_envs:", "expected an entry point package.module:callable"),
    "gymnasium id": ("CartPole-v1", "task CartPole-v1: its action space is Discrete(2)"),
}


def one_line_exit_2(argv: list[str], capsys, out: Path) -> str:
    code = train_cli.main([*argv, "--algorithm", "sac", "--steps", "10", "--output", str(out)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.startswith("dac-train: ") and err.count("\n") == 1 and "Traceback" not in err, err
    assert not out.exists()  # before any work
    return err


@pytest.mark.parametrize("case", list(BAD_YAML))
def test_a_bad_task_yaml_is_one_line_naming_file_and_field(case, tmp_path, capsys):
    text, words = BAD_YAML[case]
    path = yaml_file(tmp_path, text)
    err = one_line_exit_2(["--task", "user_envs:point_mass", "--task-config", str(path)], capsys, tmp_path / "run")
    assert f"task config {path}: " in err and words in err, err


@pytest.mark.parametrize("case", list(BAD_TASKS))
def test_a_bad_entry_point_is_one_line_saying_what_is_wrong(case, tmp_path, capsys):
    task, words = BAD_TASKS[case]
    err = one_line_exit_2(["--task", task], capsys, tmp_path / "run")
    assert words in err, err


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--task", "user_envs:point_mass", "--task-config", "no/such.yaml"], "no/such.yaml: no such file"),
        (["--task", "Hopper-v5", "--task-config", "x.yaml"], "--task Hopper-v5 is a registered task"),
        (["--task", "user_envs:point_mass", "--checkpoint-dir", "ckpt"], "cannot be checkpointed; leave it out"),
    ],
)
def test_other_bad_inputs_are_one_line(argv, words, tmp_path, capsys):
    assert words in one_line_exit_2(argv, capsys, tmp_path / "run")


def test_a_module_that_fails_on_import(tmp_path, monkeypatch, capsys):
    (tmp_path / "broken_task_mod.py").write_text("raise ImportError('needs the robot SDK')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    err = one_line_exit_2(["--task", "broken_task_mod:make_env"], capsys, tmp_path / "run")
    assert "module broken_task_mod is not importable (ImportError: needs the robot SDK" in err


def test_the_console_script_imports_from_the_current_directory(tmp_path):
    """dac-train as installed (no current directory on its sys.path): the module beside it is found, its YAML
    refused in one line with exit code 2."""
    (tmp_path / "cwd_task_mod.py").write_text((HERE / "user_envs.py").read_text())
    yaml_file(tmp_path, "mu: fast\n", "cwd_task_mod.yaml")
    script = Path(sys.executable).with_name("dac-train")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", TASK_CONFIG_ENV)}
    p = subprocess.run(
        [str(script), "--task", "cwd_task_mod:point_mass"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert p.stderr.strip() == (
        f"dac-train: task config {tmp_path / 'cwd_task_mod.yaml'}: field 'mu': cannot read 'fast' as float"
    )


# ---- dac-launch and the nodes ---------------------------------------------------------------------------
def test_launcher_passes_the_yaml_to_the_nodes_and_states_the_row(tmp_path, capsys):
    from dac_ros.ros import launch, schema

    path = yaml_file(tmp_path, "mu: 5.0\n")
    task = "user_envs:inverted_pendulum"  # a MuJoCo environment: the sim node snapshots its state
    launcher = launch.Launcher(
        [f"task:={task}", f"task_config:={path}", "algorithm:=dac", f"output:={tmp_path / 'run'}"]
    )
    launcher.preflight()
    out = capsys.readouterr().out
    assert f"[launch] task {task} (observation 4, action 1): mu from {path}; the rest from Hopper-v5" in out
    assert launcher.env()[TASK_CONFIG_ENV] == str(path) and launcher.run.task == task
    assert launcher.run_id.startswith("user_envs.inverted_pendulum_dac_s0_")  # no ':' in the folder's name
    # what a node checks on start-up (schema.check_parameters, then NodeParameters: config_for of the task)
    run = schema.check_parameters({"task": task, "algorithm": "dac"})
    assert config_for(run.algorithm, run.task).mu == 5.0


def test_launcher_refuses_a_checkpoint_dir_for_a_task_the_sim_cannot_snapshot(tmp_path, capsys):
    from dac_ros.ros import launch

    ckpt = tmp_path / "ckpt"
    argv = ["task:=user_envs:point_mass", f"checkpoint_dir:={ckpt}", f"output:={tmp_path / 'run'}"]
    assert launch.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert f"checkpoint_dir:={ckpt}: task user_envs:point_mass is not a MuJoCo environment (no qpos/qvel" in err
    assert not (tmp_path / "run").exists() and not ckpt.exists()


@pytest.mark.dds
@pytest.mark.parametrize("task", ["user_envs:point_mass", "Pendulum-v1"])
def test_a_task_that_is_not_mujoco_trains_through_the_sim_node_with_evaluations(
    task, domain_id, probe, tmp_path, monkeypatch
):
    """Through the nodes (lockstep), with an evaluation round every 100 steps: the sim keeps no checkpoint of an
    environment without a MuJoCo state and says so, where it used to exit 1 as the first round began."""
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(p for p in (str(HERE), os.environ.get("PYTHONPATH")) if p))
    path = yaml_file(tmp_path, "max_episode_steps: 40\n")
    out = tmp_path / "run"
    args = [f"task:={task}", "algorithm:=sac", "total_steps:=200", "warmup_steps:=50", "eval_interval:=100"]
    args += ["eval_episodes:=1", "hidden:=[16,16]", "batch_size:=16", "rerun:=none", "progress:=0", f"output:={out}"]
    if task.startswith("user_envs"):
        args.append(f"task_config:={path}")
    code, text = probe.run([str(Path(sys.executable).parent / "dac-launch"), *args], tmp_path / "launch.log", 240)
    assert code == 0, text[-4000:]
    assert f"task {task} is not a MuJoCo environment, so no checkpoints" in text
    assert "checkpoints: none" in text and not (out / "checkpoints").exists()
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert [int(r["env_step"]) for r in rows] == [100, 200] and {r["task"] for r in rows} == {task}


def test_launcher_refuses_a_bad_yaml_in_one_line(tmp_path, capsys):
    from dac_ros.ros import launch

    path = yaml_file(tmp_path, "batch_size: -3\n")
    assert launch.main(["task:=user_envs:point_mass", f"task_config:={path}", f"output:={tmp_path / 'run'}"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"task config {path}: field 'batch_size': -3 is out of range [1, inf]" in err
    assert not (tmp_path / "run").exists()
