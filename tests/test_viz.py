"""The Rerun logger (dac_ros.viz): a short real training run logged to an .rrd (the RunLogger as a hook of
the in-process trainer), read back with Rerun's own reader (rerun.chunk.RrdReader, wrapped by
dac_ros.viz.load_rrd and load_blueprint), and the multi-process part files."""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
import torch

from dac_ros.config import RunConfig
from dac_ros.run.evaluation import EpisodeRecord, EvaluationRecord
from dac_ros.viz import (
    APPLICATION_ID,
    RunLogger,
    geom_primitive,
    load_blueprint,
    load_rrd,
    make_logger,
    parse_sink,
)

ROOT = Path(__file__).resolve().parent.parent
SAC_RUN = dict(
    task="InvertedPendulum-v5",
    algorithm="sac",
    total_steps=600,
    eval_interval=300,
    eval_episodes=2,
    algo={"warmup_steps": 200, "hidden": (32, 32), "batch_size": 64},
)
LEARNER_EVERY = 50
ROBOT_TRAIN_EVERY = 5


@pytest.fixture(scope="module")
def one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)  # 2 shared cores: more threads only contend
    yield
    torch.set_num_threads(n)


def _train(run: RunConfig, out: Path, run_id: str):
    from dac_ros.run.trainer import InProcessTrainer  # here: the unit tests below need no trainer

    logger = RunLogger(
        run_id,
        "trainer",
        sink="rrd",
        out_dir=out,
        learner_every=LEARNER_EVERY,
        robot_train_every=ROBOT_TRAIN_EVERY,
        quiet=True,
    )
    trainer = InProcessTrainer(run, hooks=[logger])
    trainer.train()
    trainer.close()
    logger.close()
    return trainer, logger, load_rrd(logger.rrd_path)


@pytest.fixture(scope="module")
def sac_run(tmp_path_factory, one_thread):
    return _train(RunConfig(**SAC_RUN), tmp_path_factory.mktemp("viz_sac"), "test-sac-run")


@pytest.fixture(scope="module")
def dac_run(tmp_path_factory, one_thread):
    """DAC on a few random-policy 'demonstrations' (enough to exercise discriminator and support logging)."""
    from dac_ros.envs import make_env
    from dac_ros.run.demos import save_npz
    from dac_ros.types import Demonstrations

    out = tmp_path_factory.mktemp("viz_dac")
    env, rng = make_env("InvertedPendulum-v5", 1), np.random.default_rng(0)
    rows: dict[str, list] = {k: [] for k in ("obs", "actions", "next_obs", "rewards", "dones", "episode_ids")}
    returns = {}
    for ep in range(5):
        obs, _ = env.reset(seed=ep)
        done, total = False, 0.0
        while not done:
            a = rng.uniform(-1, 1, size=1).astype(np.float32)
            nxt, r, term, trunc, _ = env.step(a)
            for k, v in zip(rows, (obs, a, nxt, r, term, ep)):
                rows[k].append(v)
            obs, done, total = nxt, term or trunc, total + r
        returns[ep] = total
    demos = Demonstrations(**{k: np.asarray(v) for k, v in rows.items()}, returns=returns)
    save_npz(out / "demos.npz", demos)
    run = RunConfig(
        task="InvertedPendulum-v5",
        algorithm="dac",
        total_steps=400,
        eval_interval=400,
        eval_episodes=1,
        demos=str(out / "demos.npz"),
        algo={
            "warmup_steps": 200,
            "hidden": (32, 32),
            "disc_hidden": (32, 32),
            "rnd_hidden": (32, 32),
            "rnd_epochs": 5,
            "batch_size": 64,
        },
    )
    return _train(run, out, "test-dac-run")


# ---- the SAC run ----------------------------------------------------------------------------------
def test_recording_identity(sac_run):
    _, logger, rec = sac_run
    assert logger.rrd_path == logger.rrd_path.parent / "trainer.rrd"
    assert logger.rrd_path.parent.parts[-2:] == ("test-sac-run", "rerun")
    assert rec.recording_ids == {"test-sac-run"}
    assert rec.application_ids == {APPLICATION_ID}
    assert rec.blueprints == 1  # the trainer sends the layout
    assert logger.open_command() == f"rerun {logger.rrd_path.parent}/*.rrd"


def test_entity_paths(sac_run):
    _, _, rec = sac_run
    expected = {
        "/learner/loss/q",
        "/learner/loss/policy",
        "/learner/policy/entropy_coef",
        "/learner/value/q_mean",
        "/learner/throughput/updates_per_s",
        "/learner/replay/size",
        "/learner/policy/version",
        "/sim/reward/delayed",
        "/sim/reward/true",
        "/sim/episode/true_return",
        "/sim/episode/delayed_return",
        "/sim/episode/length",
        "/evaluation/returns",
        "/evaluation/return/mean",
        "/evaluation/return/upper",
        "/evaluation/return/lower",
        "/evaluation/episode/true_return",
        "/evaluation/log",
        "/evaluation/robot/rail",
        "/evaluation/robot/cart",
        "/evaluation/robot/cpole",
        "/evaluation/robot/root",
        "/sim/robot/rail",
        "/sim/robot/cart",
        "/sim/robot/cpole",
    }
    missing = expected - set(rec.entities)
    assert not missing, f"missing entities {sorted(missing)}; have {sorted(rec.entities)}"
    # every data entity lives under one of the node roots (or Rerun's own /__properties)
    roots = {e.split("/")[1] for e in rec.entities}
    assert roots <= {"learner", "sim", "evaluation", "trainer", "__properties"}, roots


def test_losses_finite_and_windowed(sac_run):
    trainer, _, rec = sac_run
    updates = trainer.core.update_steps
    assert updates > 300
    for entity in ("learner/loss/q", "learner/loss/policy", "learner/value/q_mean", "learner/policy/entropy"):
        series = rec.scalars(entity, "update_step")
        assert len(series) == math.ceil(updates / LEARNER_EVERY), (entity, len(series))
        assert all(math.isfinite(v) for _, v in series), entity
    steps = [t for t, _ in rec.scalars("learner/loss/q", "update_step")]
    assert steps[-1] == updates and steps[0] == LEARNER_EVERY
    assert all(v > 0 for _, v in rec.scalars("learner/throughput/updates_per_s", "update_step"))
    sizes = [v for _, v in rec.scalars("learner/replay/size", "update_step")]
    assert sizes == sorted(sizes) and sizes[-1] == len(trainer.core.algo.replay)
    assert rec.scalars("learner/policy/version", "update_step")[-1][1] == trainer.core.policy_version


def test_env_step_timeline_increasing(sac_run):
    trainer, _, rec = sac_run
    rows = rec.entities["/learner/loss/q"]
    env_steps = [t for t in rows.times["env_step"] if t is not None]
    assert len(env_steps) >= 2 and all(b > a for a, b in zip(env_steps, env_steps[1:])), env_steps
    delayed = rec.scalars("sim/reward/delayed")
    assert [t for t, _ in delayed] == list(range(1, trainer.run.total_steps + 1))
    true = rec.scalars("sim/reward/true")
    # over finished episodes the delayed stream pays what the true reward sums to (windows of 10,
    # the remainder on an episode's last step)
    end = [e.env_step for e in trainer.episodes if not e.evaluation][-1]
    assert sum(v for t, v in delayed if t <= end) == pytest.approx(sum(v for t, v in true if t <= end))
    wall = [t for t in rows.times["wall_time"] if t is not None]
    assert wall == sorted(wall)


def test_evaluation_returns_match_trainer(sac_run):
    trainer, _, rec = sac_run
    assert len(trainer.evaluations) == 2
    logged = rec.entities["/evaluation/returns"].series("env_step")
    assert logged == [(e.env_step, list(e.returns)) for e in trainer.evaluations]
    means = rec.scalars("evaluation/return/mean")
    assert means == [(e.env_step, pytest.approx(e.mean_return)) for e in trainer.evaluations]
    upper = dict(rec.scalars("evaluation/return/upper"))
    lower = dict(rec.scalars("evaluation/return/lower"))
    for e in trainer.evaluations:
        assert upper[e.env_step] - lower[e.env_step] == pytest.approx(2 * e.std_return)
    texts = [t[0] if isinstance(t, list) else t for t in rec.entities["/evaluation/log"].components["TextLog:text"]]
    assert any(f"env_step {trainer.evaluations[-1].env_step}" in str(t) for t in texts), texts


def test_training_episodes_match_trainer(sac_run):
    trainer, _, rec = sac_run
    train_eps = [e for e in trainer.episodes if not e.evaluation]
    logged = rec.scalars("sim/episode/true_return")
    assert [v for _, v in logged] == pytest.approx([e.true_return for e in train_eps])
    assert [t for t, _ in logged] == [e.env_step for e in train_eps]
    lengths = [v for _, v in rec.scalars("sim/episode/length")]
    assert lengths == [e.length for e in train_eps]


def test_robot_geoms_logged(sac_run):
    trainer, _, rec = sac_run
    for root in ("evaluation/robot", "sim/robot"):
        for geom in ("rail", "cart", "cpole"):
            rows = rec.entities[f"/{root}/{geom}"]
            radii = [r for r in rows.components["Capsules3D:radii"] if r is not None]
            assert len(radii) == 1 and radii[0][0] > 0  # the geometry, logged once
            transforms = [t for t in rows.components["Transform3D:translation"] if t is not None]
            assert transforms and all(np.isfinite(np.asarray(t, dtype=float)).all() for t in transforms)
    # rate limits: every step of the first evaluation episode of each round; every step of training
    # episodes whose id is a multiple of ROBOT_TRAIN_EVERY
    eval_eps = [e for e in trainer.episodes if e.evaluation]
    per_round = trainer.run.eval_episodes
    first_of_round = [eval_eps[i] for i in range(0, len(eval_eps), per_round)]
    frames = [t for t in rec.entities["/evaluation/robot/cart"].times["sim_frame"] if t is not None]
    assert len(frames) == sum(e.length for e in first_of_round) + 1  # + the geometry row
    train_eps = [e for e in trainer.episodes if not e.evaluation]
    drawn = [e for e in train_eps if e.episode_id % ROBOT_TRAIN_EVERY == 0]
    train_frames = [t for t in rec.entities["/sim/robot/cart"].components["Transform3D:translation"] if t is not None]
    unfinished = trainer.loop.episode_step if trainer.loop.episode_id % ROBOT_TRAIN_EVERY == 0 else 0
    assert len(train_frames) == sum(e.length - 1 for e in drawn) + unfinished  # last step: env already reset
    # the cart slides along the rail (x), at y = z = 0
    xyz = np.array([t[0] for t in train_frames], dtype=float)  # one translation per row
    assert xyz.shape == (len(train_frames), 3) and np.abs(xyz[:, 1:]).max() < 1e-6 and np.abs(xyz[:, 0]).max() > 0


# ---- the DAC run: discriminator, support, augmented reward -----------------------------------------
def test_dac_learner_entities(dac_run):
    trainer, _, rec = dac_run
    for entity in (
        "learner/loss/discriminator",
        "learner/loss/v",
        "learner/loss/q",
        "learner/loss/policy",
        "learner/reward/augmented",
        "learner/support/replay",
        "learner/discriminator/accuracy",
        "learner/discriminator/log_ratio",
    ):
        series = rec.scalars(entity, "update_step")
        assert series and all(math.isfinite(v) for _, v in series), entity
    for entity in ("learner/support/replay", "learner/support/demo", "learner/discriminator/accuracy"):
        assert all(0.0 <= v <= 1.0 for _, v in rec.scalars(entity, "update_step")), entity
    demo = trainer.core.demo_stats["rnd/support_on_demos"]
    assert rec.scalars("learner/support/demo", "update_step")[-1][1] == pytest.approx(demo)
    m = trainer.algo_cfg.M
    assert all(0.0 <= v <= m for _, v in rec.scalars("learner/reward/augmented", "update_step"))


def test_layout_shows_logged_entities(dac_run):
    """Every origin and entity the layout names is one the DAC run logs (a renamed entity path shows here)."""
    _, logger, rec = dac_run
    views = load_blueprint(logger.rrd_path)
    assert set(views) == set(LAYOUT)
    logged = set(rec.entities)
    for view in views.values():
        named = [
            view.origin,
            *(q[2:] for q in view.contents if q.startswith("+ ")),
            *([view.tracking] if view.tracking else []),
        ]
        for path in named:
            prefix = path.removesuffix("/**").rstrip("/") or "/"
            assert any(e == prefix or e.startswith(prefix.rstrip("/") + "/") for e in logged), (view.name, path)


# ---- units -----------------------------------------------------------------------------------------
def test_parse_sink():
    assert parse_sink("rrd") == ("rrd", True)
    assert parse_sink("serve") == ("serve", False)
    assert parse_sink("serve+rrd") == ("serve", True)
    assert parse_sink("none") == ("none", False)
    for bad in ("", "file", "serve+viewer", "none+rrd"):
        with pytest.raises(ValueError, match="rerun sink"):
            parse_sink(bad)


def test_none_sink_is_a_noop(tmp_path):
    logger = RunLogger("r", "learner", sink="none", out_dir=tmp_path)
    logger.log_learner(1, 1, {"loss/q": torch.tensor(1.0)}, replay_size=1, policy_version=1)
    logger.log_sim_step(1, 0.0)
    logger.log_episode(EpisodeRecord("a", 0, 1, False, 1, 1.0, 1.0, 1))
    logger.log_evaluation(EvaluationRecord("t", "sac", 0, 1, 1, [1.0]))
    logger.log_text("x")
    logger.close()
    assert logger.rec is None and not any(tmp_path.iterdir())


def test_make_logger_params(tmp_path, monkeypatch):
    monkeypatch.setenv("DAC_RUN_ID", "from-env")
    monkeypatch.setenv("DAC_RERUN", "none")
    assert make_logger({}, node="sim").run_id == "from-env"
    assert make_logger({}, node="sim").mode == "none"
    lg = make_logger(
        {"rerun": "rrd", "run_id": "p1", "rerun_dir": str(tmp_path), "rerun_learner_every": "7"},
        node="learner",
        quiet=True,
    )
    assert (lg.run_id, lg.mode, lg.learner_every) == ("p1", "rrd", 7)
    assert lg.rrd_path == tmp_path / "p1" / "rerun" / "learner.rrd"
    lg.close()
    assert lg.rrd_path.stat().st_size > 0
    first = lg.rrd_path.read_bytes()
    # a resumed run (same run id) writes a new part beside the first instead of overwriting it
    params = {"rerun": "rrd", "run_id": "p1", "rerun_dir": str(tmp_path)}
    again = make_logger(params, node="learner", quiet=True)
    assert again.rrd_path == tmp_path / "p1" / "rerun" / "learner.1.rrd"
    again.close()
    assert (tmp_path / "p1" / "rerun" / "learner.rrd").read_bytes() == first
    third = make_logger(params, node="learner", quiet=True)
    assert third.rrd_path.name == "learner.2.rrd"
    third.close()
    with pytest.raises(ValueError, match="rerun sink"):
        make_logger({"rerun": "bogus"}, node="sim")
    monkeypatch.delenv("DAC_RUN_ID")
    assert make_logger({"rerun": "none"}, node="sim").run_id  # a fresh one


def test_viewer_without_display_falls_back_to_rrd(tmp_path, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    lg = RunLogger("v1", "sim", sink="viewer", out_dir=tmp_path, quiet=True)
    assert lg.mode == "rrd" and "no display" in lg.messages[0]
    lg.close()


def test_geom_primitives():
    import mujoco

    xml = """<mujoco><asset><mesh name="tet" vertex="0 0 0 1 0 0 0 1 0 0 0 1"/></asset><worldbody>
      <geom type="plane" size="0 0 1"/><geom type="sphere" size=".1"/><geom type="capsule" size=".1 .2"/>
      <geom type="ellipsoid" size=".1 .2 .3"/><geom type="cylinder" size=".1 .2"/><geom type="box" size=".1 .2 .3"/>
      <geom type="mesh" mesh="tet"/></worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    kinds = [type(geom_primitive(model, i)) for i in range(model.ngeom)]
    assert kinds == [rr.Boxes3D, rr.Ellipsoids3D, rr.Capsules3D, rr.Ellipsoids3D, rr.Cylinders3D, rr.Boxes3D, rr.Mesh3D]


LAYOUT = {  # view name -> (kind, origin) of the layout the trainer/learner sends
    "Evaluation return (true, undelayed)": ("TimeSeries", "/evaluation"),
    "Training episodes: true / delayed return": ("TimeSeries", "/sim/episode"),
    "Delayed reward stream": ("TimeSeries", "/sim/reward"),
    "Critic losses (Q, V)": ("TimeSeries", "/learner/loss"),
    "Policy & discriminator losses": ("TimeSeries", "/learner/loss"),
    "Support (replay vs demo) & discriminator accuracy": ("TimeSeries", "/learner"),
    "Augmented (KL) reward": ("TimeSeries", "/learner/reward"),
    "Robot (evaluation)": ("3D", "/evaluation/robot"),
    "Robot (training)": ("3D", "/sim/robot"),
    "Updates / s": ("TimeSeries", "/learner/throughput"),
    "Replay size": ("TimeSeries", "/learner/replay"),
    "Log": ("TextLog", "/"),
}


def test_blueprint_read_back(tmp_path):
    """The layout is sent once, by the node that owns it, and reads back from the .rrd view by view."""
    owner = RunLogger("bp", "learner", sink="rrd", out_dir=tmp_path, quiet=True)
    owner.close()
    views = load_blueprint(owner.rrd_path)
    assert {name: (v.kind, v.origin) for name, v in views.items()} == LAYOUT
    assert views["Critic losses (Q, V)"].contents == ["+ /learner/loss/q", "+ /learner/loss/v"]
    assert views["Evaluation return (true, undelayed)"].contents == ["+ /evaluation/return/**", "+ /evaluation/returns"]
    assert views["Replay size"].contents == ["$origin/**"]
    assert (views["Robot (training)"].tracking, views["Robot (evaluation)"].tracking) == (
        "/sim/robot/root",
        "/evaluation/robot/root",
    )
    # other nodes send none, unless asked to
    sim = RunLogger("bp", "sim", sink="rrd", out_dir=tmp_path, quiet=True)
    sim.close()
    assert load_blueprint(sim.rrd_path) == {} and load_rrd(sim.rrd_path).blueprints == 0
    asked = RunLogger("bp", "sim", sink="rrd", out_dir=tmp_path, blueprint=True, quiet=True)
    asked.close()
    assert set(load_blueprint(asked.rrd_path)) == set(LAYOUT)


def test_hooks_map_to_log_methods(tmp_path):
    """The RunHooks a session calls, without a trainer: demonstrations' support once (on_demonstrations
    before on_start, as the session calls them), the run's config, a learner window, an episode, a flush."""
    from types import SimpleNamespace

    lg = RunLogger("hooks", "trainer", sink="rrd", out_dir=tmp_path, learner_every=2, quiet=True)
    run = SimpleNamespace(task="InvertedPendulum-v5", algorithm="dac", seed=3, total_steps=100, reward_delay=10)
    lg.on_demonstrations(0, 0, {"rnd/support_on_demos": 0.5})
    lg.on_start(run, None, {"rnd/support_on_demos": 0.5})
    for u in (1, 2):
        lg.on_learner(u, 10 + u, {"loss/q": float(u)}, replay_size=u, policy_version=u)
    lg.on_episode(EpisodeRecord("t", 0, 12, False, 0, 2.0, 1.5, 12))
    lg.on_close()
    lg.close()
    rec = load_rrd(lg.rrd_path)
    assert rec.entities["/__properties/run"].static["task"] == ["InvertedPendulum-v5"]
    assert rec.entities["/__properties/run"].static["seed"] == [3]
    assert rec.scalars("learner/support/demo", "update_step") == [(0, 0.5), (2, 0.5)]  # at 0, then each window
    assert rec.scalars("learner/loss/q", "update_step") == [(2, 1.5)]
    assert rec.scalars("sim/episode/true_return") == [(12, 2.0)]


# ---- several processes, one recording ---------------------------------------------------------------
_PART = textwrap.dedent("""
    import sys
    from dac_ros.viz import RunLogger
    node, out = sys.argv[1], sys.argv[2]
    lg = RunLogger("shared-run", node, sink="rrd", out_dir=out, learner_every=10, quiet=True)
    if node == "learner":
        for u in range(1, 101):
            lg.log_learner(u, u + 200, {"loss/q": 1.0 / u}, replay_size=u, policy_version=u)
    else:
        for s in range(1, 101):
            lg.log_sim_step(s, float(s % 10 == 0))
    lg.close()
""")


def test_two_processes_one_recording(tmp_path):
    procs = [
        subprocess.Popen([sys.executable, "-c", _PART, node, str(tmp_path)], cwd=ROOT) for node in ("learner", "sim")
    ]
    assert [p.wait(timeout=60) for p in procs] == [0, 0]
    parts = sorted((tmp_path / "shared-run" / "rerun").glob("*.rrd"))
    assert [p.name for p in parts] == ["learner.rrd", "sim.rrd"]
    ids = [load_rrd(p).recording_ids for p in parts]
    assert ids == [{"shared-run"}, {"shared-run"}]
    both = load_rrd(parts)
    assert both.recording_ids == {"shared-run"}
    assert len(both.scalars("learner/loss/q", "update_step")) == 10
    assert len(both.scalars("sim/reward/delayed")) == 100
    # Rerun's own merge (what the viewer does with `rerun runs/<id>/rerun/*.rrd`): one recording store
    rerun = Path(sys.executable).with_name("rerun")
    if rerun.exists():
        merged = tmp_path / "merged.rrd"
        subprocess.run(
            [str(rerun), "rrd", "merge", *map(str, parts), "-o", str(merged)],
            check=True,
            capture_output=True,
            timeout=60,
            env={"CI": "1", "PATH": "/usr/bin:/bin"},
        )
        from rerun.chunk import RrdReader

        assert [r.recording_id for r in RrdReader(merged).recordings()] == ["shared-run"]
        m = load_rrd(merged)
        assert {"/learner/loss/q", "/sim/reward/delayed"} <= set(m.entities)


def test_other_methods_round_trip(tmp_path):
    lg = RunLogger("misc", "actor0", sink="rrd", out_dir=tmp_path, learner_every=2, quiet=True)
    assert lg.rrd_path == tmp_path / "misc" / "rerun" / "actor0.rrd"
    lg.log_scalars("actor/actor0", {"act_latency_ms": 1.5, "policy_version": torch.tensor(3)}, env_step=10)
    lg.log_text("hello", level="WARN", env_step=10)
    lg.log_support(4, torch.tensor(0.25), 0.75, env_step=20)
    for u, loss in ((5, 1.0), (6, float("nan"))):  # a non-finite window mean is logged, and warned about once
        lg.log_learner(u, 20 + u, {"loss/q": torch.tensor(loss)}, replay_size=u, policy_version=u)
    lg.close()
    rec = load_rrd(lg.rrd_path)
    assert rec.blueprints == 0  # only learner/trainer/launcher send the layout
    assert rec.scalars("actor/actor0/act_latency_ms") == [(10, 1.5)]
    assert rec.scalars("actor/actor0/policy_version") == [(10, 3.0)]
    assert rec.scalars("learner/support/replay", "update_step") == [(4, 0.25)]
    assert [v for _, v in rec.scalars("learner/support/demo", "update_step")] == [0.75, 0.75]
    assert math.isnan(rec.scalars("learner/loss/q", "update_step")[0][1])
    texts = rec.entities["/actor0/log"].components["TextLog:text"]
    assert ["hello"] in texts and any("loss/q is nan" in str(t) for t in texts)
