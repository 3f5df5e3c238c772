"""Typed hyperparameters: Section 5.1 defaults and the per-task values of Table 1.

Every field has a one-line docstring and its allowed values as field metadata (`dac_ros.fields`: a
range, choices or a check), validated when a config is built, wherever its values come from. The
`dac-train` flags (`dac_ros.run.cli`) and the ROS parameters (`--ros-args -p name:=value`,
`--params-file`; `dac_ros.ros.params`) are generated from the same fields, by name.

Table 1 lives only in `TASKS`: the task-specific fields of `DACConfig` have no default, so a DAC config
comes from `DACConfig.for_task(task)` or `config_for("dac", task)`. `CONFIGS` maps algorithm names to
their config classes; the algorithms (`dac_ros.algos`) refer to these classes, not the reverse.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from dac_ros.fields import (
    Range,
    check_field,
    checked,
    chosen,
    convert,
    field_types,
    ranged,
    split_assignment,
    validate,
)
from dac_ros.tasks import (
    TABLE1_SIZES,
    TASK_FIELDS,
    TASKS,
    TEST_TASKS,
    TaskSpec,
    UserTask,
    is_entry_point,
    is_user_task,
    nearest_row,
    read_task_config,
    task_config_path,
    unknown_task,
)


def task_spec(name: str) -> TaskSpec:
    """The TaskSpec of `name`: a TASKS or TEST_TASKS entry, else a user task (`module:callable`, or another
    registered Gymnasium id: `user_task`, docs/tasks.md); a ValueError naming the known tasks otherwise."""
    if name in TASKS:
        return TASKS[name]
    if name in TEST_TASKS:
        return TEST_TASKS[name]
    if is_user_task(name):
        return user_task(name).spec
    raise unknown_task(name)


def _known_task(name: str) -> None:
    task_spec(name)  # ValueError naming the known tasks (a user task: what is wrong with its entry point or YAML)


_USER_TASKS: dict[tuple[str, str, str], UserTask] = {}


def user_task(name: str) -> UserTask:
    """User task `name` resolved (docs/tasks.md): its environment built once and checked (dac_ros.envs: importable,
    callable, a gymnasium.Env with Box spaces), its YAML read (`task_config_path`), and the fields the YAML leaves out
    taken from its `like:` row or else the nearest Table 1 row (`nearest_row`; `bag` is never taken from a row).
    ValueError with the one line that says what is wrong."""
    if ":" in name and not is_entry_point(name):
        raise ValueError(f"task {name!r}: expected an entry point package.module:callable (dotted Python names)")
    path = task_config_path(name)
    values = read_task_config(path) if path is not None else {}
    key = (name, str(path or ""), repr(sorted(values.items())))
    if key in _USER_TASKS:
        return _USER_TASKS[key]
    from dac_ros.envs import env_spec

    env = env_spec(name)
    if "like" in values:
        row, reason = values["like"], "named by like:"
    else:
        row = nearest_row(env.obs_dim, env.act_dim)
        reason = (
            f"the nearest Table 1 row by observation/action size ({TABLE1_SIZES[row][0]}, "
            f"{TABLE1_SIZES[row][1]}; the least |ln(obs/obs_row)| + |ln(act/act_row)|)"
        )
    base = task_spec(row)
    fields = {f: getattr(base, f) for f in TASK_FIELDS} | {"bag": ""}
    given = tuple(f for f in TASK_FIELDS if f in values)
    spec = TaskSpec(env_id=name, **(fields | {f: values[f] for f in given}))
    resolved = UserTask(spec, row, reason, str(path or ""), given, env.obs_dim, env.act_dim)
    _USER_TASKS[key] = resolved
    return resolved


def _known_algorithm(name: str) -> None:
    config_class(name)  # ValueError naming the known algorithms


def _device(name: str) -> None:
    if name not in ("auto", "cpu", "cuda") and not (name.startswith("cuda:") and name[5:].isdigit()):
        raise ValueError(f"{name!r} is not auto, cpu, cuda or cuda:N")


def _linear_backend(name: str) -> None:
    if name.startswith("onednn"):  # (torch imported only then)
        from dac_ros.algos.common import onednn

        if not onednn.onednn_available():
            raise ValueError(
                f"{name!r} needs oneDNN, which this torch lacks (torch.backends.mkldnn.is_available() is False); "
                "use 'aten'"
            )


def _build(cls: type, values: dict[str, Any]) -> Any:
    """cls(**values) with a clear error for names that are not fields of `cls`."""
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise ValueError(f"{cls.__name__} has no field(s) {unknown}; fields: {sorted(names)}")
    return cls(**values)


COMPILE_ENV = "DAC_COMPILE"
"""Environment variable that sets AlgoConfig.compile where no config, flag or parameter does ("0" or "1")."""


def default_compile() -> bool:
    """AlgoConfig.compile's default: on, unless DAC_COMPILE=0 (the test suite's setting: a cold compile costs
    30-70 s per algorithm instance). ValueError naming the variable for any other value."""
    value = os.environ.get(COMPILE_ENV, "1").strip().lower()
    if value not in ("0", "1", "true", "false"):
        raise ValueError(f"{COMPILE_ENV}={os.environ[COMPILE_ENV]!r}: expected 0 or 1 (or true/false)")
    return value in ("1", "true")


@dataclass
class AlgoConfig:
    """Hyperparameters shared by every algorithm of the project (Section 5.1)."""

    hidden: tuple[int, ...] = (256, 256)
    """Section 5.1: two hidden layers of 256 units, ReLU."""
    lr: float = ranged(3e-4, 0.0, 1.0, low_open=True)
    """Section 5.1: Adam learning rate for all networks."""
    gamma: float = ranged(0.99, 0.0, 1.0)
    """Discount (the paper does not state it; 0.99 as in the SAC code it builds on)."""
    tau: float = ranged(0.005, 0.0, 1.0)
    """Polyak rate of the target networks (not stated in the paper; SAC's value)."""
    batch_size: int = ranged(256, 1)
    """Table 1: batch size (256 for every task; config_for takes it from TASKS)."""
    updates_per_step: int = ranged(1, 0, 1000)
    """Section 5.1: K, gradient updates per environment step."""
    warmup_steps: int = 5000
    """Uniform random actions before training starts (not stated in the paper)."""
    replay_size: int = 1_000_000
    """Replay buffer capacity."""
    device: str = checked("auto", _device)
    """'auto' (CUDA when present), 'cpu', 'cuda' or 'cuda:N'."""
    compile: bool = field(default_factory=default_compile)
    """torch.compile each off-policy update as one graph (forward, backward, Adam; compiled at start-up,
    `Algorithm.warm_up`); eager when False or where torch.compile is unavailable (announced). Default on
    (`DAC_COMPILE=0` makes eager the default)."""
    precision: str = chosen("fp32", ("fp32", "bf16"))
    """Hidden-layer matmuls in float32, or bfloat16 autocast (refused on CPUs without native bf16)."""
    cuda_graphs: bool = True
    """compile=true on a CUDA device: the compiled update replayed as CUDA graphs (torch.compile mode
    "reduce-overhead", dac_ros/algos/common/compiled.py); no effect on the CPU."""
    linear_backend: str = chosen("aten", ("aten", "onednn", "onednn_wide"), check=_linear_backend)
    """The networks' linear layers (nn.Linear and the ensembles' EnsembleLinear) on torch's default GEMM (aten), or
    forward and backward in oneDNN (onednn: faster on AVX-512 EPYC CPUs at 1 thread; dac_ros/algos/common/onednn.py),
    or only the layers at least 256 wide on both sides in oneDNN (onednn_wide). CPU, float32 only (not with bf16)."""

    def __post_init__(self) -> None:
        validate(self)
        if self.linear_backend != "aten" and self.precision != "fp32":
            raise ValueError(
                f"{type(self).__name__}.linear_backend={self.linear_backend!r} runs float32 GEMMs only, not with "
                f"precision={self.precision!r}; set linear_backend='aten' or precision='fp32'"
            )

    @classmethod
    def task_defaults(cls, spec: TaskSpec) -> dict[str, Any]:
        """The values of this config that depend on the task: Table 1's batch size."""
        return {"batch_size": spec.batch_size}

    @classmethod
    def for_task(cls, task: str, **overrides: Any) -> AlgoConfig:
        """The config for `task` (`task_defaults`) with `overrides` applied."""
        return _build(cls, {**cls.task_defaults(task_spec(task)), **overrides})


@dataclass
class SACConfig(AlgoConfig):
    """Soft Actor-Critic (Haarnoja et al. 2018, with automatic temperature)."""

    init_entropy_coef: float = ranged(1.0, 0.0, low_open=True)
    """Initial entropy temperature."""
    autotune_entropy: bool = True
    """Learn the temperature towards target entropy -|A|."""
    target_update_interval: int = ranged(1, 1)
    """Updates between target network Polyak steps."""


@dataclass
class DACConfig(AlgoConfig):
    """Demonstration Actor Critic (Section 4.2, Algorithm 1, Table 1). alpha, mu and M have no default:
    they are the task's (DACConfig.for_task, config_for)."""

    alpha: float = field(kw_only=True, metadata={"range": Range(0.0)})
    """Table 1: extrinsic reward scale coefficient (multiplies r in the Q target, Eq. 10)."""
    mu: float = field(kw_only=True, metadata={"range": Range(0.0)})
    """Table 1: temperature of the support estimate exp(-mu * err), Eq. 15."""
    M: float = field(kw_only=True, metadata={"range": Range(0.0, low_open=True)})
    """Table 1: upper bound of the augmented reward; the reward is clipped to (0, M) (Appendix D)."""
    twin_q: bool = True
    """Two Q networks, min taken in Eq. 9 and Eq. 13 (as the SAC code DAC builds on); False: one Q."""
    disc_hidden: tuple[int, ...] = (256, 256)
    """Discriminator D_w(s, a) hidden layers (interpretation: the paper sizes only the policy and value
    networks, 2x256 in Section 5.1; the discriminator gets the same)."""
    disc_updates_per_step: int = ranged(1, 0, 1000)
    """Discriminator updates per inner iteration k (Algorithm 1 line 6)."""
    rnd_hidden: tuple[int, ...] = (256, 256)
    """Hidden layers of the RND label and predictor networks (Eq. 14)."""
    rnd_output_dim: int = ranged(1, 1)
    """RND output size; the paper's f maps a state to a scalar."""
    rnd_epochs: int = 200
    """Epochs of predictor training on the demonstration states before RL starts (Eq. 14)."""
    rnd_fit_window: int = ranged(0, 0)
    """0 (the default) runs all rnd_epochs (Eq. 14's argmin, approximated by the whole schedule); N > 0 stops
    the fit once the mean loss of its last N epochs is less than 10% below that of the N before. The default was
    5 until 3 seeds on delayed Hopper-v5 learned better with the whole fit (results/hopper_delayed_rndfit/)."""
    rnd_normalize: bool = True
    """Standardise states with demonstration mean/std before RND (paper silent; scale-invariance)."""
    policy_reg: float = 0.0
    """Weight of 0.5 (mean(log_std^2) + mean(mean^2)) of the pre-tanh Gaussian added to Eq. 13: the
    regulariser (1e-3) of the SAC code that DAC's V/Q/V-target structure follows (Haarnoja et al.'s
    implementation; the paper is silent). 0 is Eq. 13 as written; docs/algorithm.md, "Policy std"."""
    entropy_outside_support: float = 0.0
    """Entropy bonus weight on states outside the support (paper: none; Eq. 9/13 have no such term)."""
    exact_log_pi: bool = False
    """Eq. 13's KL term differentiated with the policy's exact log-density: ind(s) * (log D/(1-D) + log pi -
    sg(log pi)). The value stays the discriminator's estimate; the gradient gains the path gradient of log pi,
    which a discriminator cannot resolve for a narrow pi (measured: 1/700-1/3500 of it, at cosine ~0). False
    is Eq. 13 as written; docs/algorithm.md, "Policy std"."""
    mu_factor: float = ranged(1.0, 0.0, low_open=True)
    """Multiplies Table 1's mu in Eq. 15 (the indicator exp(-mu * mu_factor * err)). 1 is Table 1. With this
    RND (a scalar label network under PyTorch's default initialisation, outputs spread 0.06-0.10 over D_E),
    Table 1's mu scores random-action states 0.90-0.995 (measured, docs/algorithm.md "Support estimator
    inputs"); 10 keeps D_E at 0.97-1.00 on every task, the paper's criterion for mu."""
    use_kl_reward: bool = True
    """Ablation (Fig. 2): False removes the KL augmented reward from the V target (Eq. 9)."""
    use_kl_policy_loss: bool = True
    """Ablation (Fig. 2): False removes the direct KL term from the policy loss (Eq. 13)."""
    disc_logit_clip: float = ranged(20.0, 0.0, low_open=True)
    """|log D/(1-D)| clip inside the policy loss to keep gradients finite (numerical guard)."""
    # ---- switches beyond the paper (docs/algorithm.md, "DAC+: the switches"); each off position is the paper's ----
    n_step: int = ranged(1, 1, 1000)
    """Eq. 10's Q-hat with an n-step return: alpha sum_{k<n'} gamma^k r_{t+k} + gamma^{n'} (1 - d) V_target(s_{t+n'})
    (n' <= n: the window stops at the episode's end). 10 spans the N = 10 reward delay, as DDPGfD's n-step loss does;
    the augmented reward of Eq. 9 at the n' - 1 intermediate states is left out (it is V's, at s_{t+n'}). 1 is
    Eq. 10 as written."""
    demo_batch_fraction: float = ranged(0.0, 0.0, 1.0)
    """Share of each policy/V/Q batch (Eq. 9, 10, 13) drawn from D_E with its recorded delayed rewards (with
    n_step, its n-step returns), the rest from replay D; 0.5 is symmetric sampling. 0 is the paper: D alone."""
    critic_layer_norm: bool = False
    """LayerNorm (no affine) after every hidden layer of Q and V, before the ReLU. False is Section 5.1's plain MLP."""
    disc_form: str = chosen("ratio", ("ratio", "log_pi_e"))
    """'ratio' (Theorem 2 as written): the discriminator's output is the logit log D/(1-D) ~ log pi/pi_E.
    'log_pi_e': the logit is log pi(a|s) - g_w(s, a), with log pi the policy's exact log-density (not trained
    through D) and g_w the network, so at Theorem 2's optimum g_w = log pi_E: the discriminator estimates log pi_E
    alone, and Eq. 9 and Eq. 13 use the exact log pi (its path and parameter gradients in Eq. 13) minus g_w (its
    action gradient). No clip of the logit in Eq. 13 here (disc_logit_clip guards the raw logit only).
    exact_log_pi is then implied and must stay false."""
    disc_grad_penalty: float = ranged(0.0, 0.0)
    """Weight of a zero-centred penalty E[||d/da log D/(1-D)(s, a_u)||^2] on the discriminator loss (Theorem 2),
    a_u = u a_pi + (1 - u) a_E with u ~ U(0, 1) per pair, against a discriminator that separates the agent from D_E
    outright (Humanoid-v5). 0 is Theorem 2's loss alone."""
    kl_decay_updates: int = ranged(0, 0)
    """N > 0: both KL terms, the augmented reward of Eq. 9 and the KL term of Eq. 13, are weighted by w, which falls
    linearly from 1 at the first update to kl_final_weight at update N and stays there (as POfD's lambda1 decays):
    the imitation that lifts DAC early anchors it later to pi_E on every state the support estimate accepts (near
    all), and a policy that passes the demonstrator is pulled back. 0 is Eq. 9 and Eq. 13 as written (w = 1)."""
    kl_final_weight: float = ranged(1.0, 0.0, 1.0)
    """w after kl_decay_updates updates (read only where kl_decay_updates > 0)."""
    eval_policy_tau: float = ranged(0.0, 0.0, 1.0)
    """tau > 0: the evaluation episodes (Section 5.1) act with a Polyak average of the policy's parameters,
    theta_bar <- (1 - tau) theta_bar + tau theta after every step of Eq. 13 (as V_target follows V), instead of
    the latest theta; training, its behaviour policy and every loss are unchanged. The weights carry both
    (`networks.EvalAveragedPolicy`). 0 is Section 5.1's protocol: the latest policy."""

    @classmethod
    def task_defaults(cls, spec: TaskSpec) -> dict[str, Any]:
        """Table 1 values of the task: alpha, mu, M and the batch size."""
        return dict(alpha=spec.alpha, mu=spec.mu, M=spec.M, batch_size=spec.batch_size)


@dataclass
class DACPlusConfig(DACConfig):
    """DAC+ (`algorithm dac_plus`): DAC with the switches beyond the paper that the screening on delayed Hopper-v5
    selected, on by default (docs/algorithm.md, "DAC+: which one to use"): Eq. 13 differentiated with the exact
    log pi, D_E with its delayed rewards in half of every policy/V/Q batch, 10-step Q targets across the reward
    delay, and LayerNorm critics. Each can be set back (`--set n_step=1` ...); `dac` stays the paper's method."""

    exact_log_pi: bool = True
    demo_batch_fraction: float = ranged(0.5, 0.0, 1.0)
    n_step: int = ranged(10, 1, 1000)
    critic_layer_norm: bool = True


@dataclass
class RunConfig:
    """What a training run does around the algorithm: task, seed, evaluation, publishing."""

    task: str = checked("Hopper-v5", _known_task)
    """Gymnasium task id (one of TASKS or TEST_TASKS), another Gymnasium id or a module:callable (docs/tasks.md)."""
    algorithm: str = checked("dac", _known_algorithm)
    """dac (the paper's), dac_plus (DAC+), or a baseline: sac, gail, pofd, pofd_bc, ddpgfd or rlpd (CONFIGS)."""
    seed: int = ranged(0, 0, 2**31 - 1)
    """Seed of everything (environment, networks, sampling)."""
    total_steps: int = ranged(100_000, 1)
    """Environment steps of training."""
    reward_delay: int = 10
    """N: delayed reward window (Section 5.1); 0 or 1 gives the dense reward."""
    eval_interval: int = 10_000
    """Section 5.1: evaluate every this many environment steps (0: only at the end)."""
    eval_episodes: int = ranged(10, 0, 10_000)
    """Section 5.1: episodes per evaluation."""
    weights_interval: int = ranged(1, 1)
    """W: emit policy weights every W updates."""
    demos: str = ""
    """Demonstration bag (directory or .mcap) or .npz; empty for none."""
    demo_trajectories: int = 0
    """Use at most this many demonstration trajectories (0 = all)."""
    checkpoint_dir: str = ""
    """Directory for checkpoints; empty disables checkpointing."""
    checkpoint_interval: int = ranged(10_000, 1)
    """Environment steps between checkpoints (10k: a killed run loses minutes, not hours)."""
    results: str = ""
    """CSV file the evaluation rows are appended to; empty disables."""
    train_stats: str = ""
    """CSV file of the learner's statistics, one mean per window (dac_ros/run/train_stats.py); empty disables."""
    train_stats_interval: int = ranged(5_000, 1)
    """Environment steps per window of train_stats."""
    algo: dict[str, Any] = field(default_factory=dict)
    """Overrides of the algorithm config fields (checked against config_for(algorithm, task))."""

    def __post_init__(self) -> None:
        validate(self)
        config_for(self.algorithm, self.task, self.algo)  # ValueError naming a bad override


@dataclass
class RerunConfig:
    """How a process logs its part of the run's Rerun recording (the options of dac_ros.viz.RunLogger).
    As ROS parameters each field is `rerun_<field>`, except `sink` (`rerun`) and `out_dir` (`rerun_dir`):
    RERUN_PARAMS. Empty strings are unset; `resolved()` fills sink and out_dir from the environment."""

    sink: str = ""
    """rrd | serve | viewer | connect | none, or serve+rrd ... ('': $DAC_RERUN, else rrd)."""
    out_dir: str = ""
    """Root of the run directories for .rrd files ('': $DAC_RERUN_DIR, else runs)."""
    learner_every: int = ranged(100, 1)
    """Learner statistics are averaged and logged every this many updates."""
    flush_s: float | None = None
    """Buffered scalars and robot frames are sent at least this often, in seconds (unset: 5 for rrd alone, 1 live)."""
    robot_train_every: int = 20
    """Draw every step of one training episode in this many (0: never)."""
    robot_eval_episodes: int = 1
    """Draw every step of this many evaluation episodes per round (0: all)."""
    grpc_port: int = ranged(9876, 1, 65535)
    """Port of the gRPC server (sink serve) or of the native viewer (sink viewer)."""
    web_port: int = ranged(9090, 1, 65535)
    """Port of the web viewer (sink serve)."""
    bind: str = "0.0.0.0"
    """Address the serve sink listens on (0.0.0.0: reachable from other machines)."""
    connect: str = ""
    """URL for sink connect ('': rerun+http://127.0.0.1:<grpc_port>/proxy)."""

    def __post_init__(self) -> None:
        validate(self)

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> RerunConfig:
        """From ROS parameter or launch argument values keyed by RERUN_PARAMS names (others are ignored;
        None and '' are unset); strings are parsed. ValueError naming the parameter otherwise."""
        values = {}
        for name, key in RERUN_PARAMS.items():
            value = params.get(name)
            if value is None or value == "":
                continue
            try:
                values[key] = convert(value, field_types(cls)[key])
            except ValueError as e:
                raise ValueError(f"parameter {name}: {e}") from None
        return cls(**values)

    def resolved(self, environ: Mapping[str, str] = os.environ) -> RerunConfig:
        """A copy with sink and out_dir set: from $DAC_RERUN and $DAC_RERUN_DIR when empty, else rrd and runs."""
        return dataclasses.replace(
            self,
            sink=self.sink or environ.get("DAC_RERUN") or "rrd",
            out_dir=self.out_dir or environ.get("DAC_RERUN_DIR") or "runs",
        )


def rerun_param(name: str) -> str:
    """The ROS parameter / launch argument of the RerunConfig field `name`: rerun_<name>, but rerun (sink) and
    rerun_dir (out_dir)."""
    return {"sink": "rerun", "out_dir": "rerun_dir"}.get(name, f"rerun_{name}")


RERUN_PARAMS: dict[str, str] = {rerun_param(f.name): f.name for f in dataclasses.fields(RerunConfig)}
"""ROS parameter / launch argument name -> RerunConfig field: rerun, rerun_dir, rerun_learner_every, ..."""


def config_class(algorithm: str) -> type[AlgoConfig]:
    """The config class of `algorithm`; ValueError naming the known algorithms otherwise."""
    if algorithm not in CONFIGS:
        raise ValueError(f"unknown algorithm {algorithm!r}; known: {', '.join(sorted(CONFIGS))}")
    return CONFIGS[algorithm]


def config_for(algorithm: str, task: str, overrides: Mapping[str, Any] | None = None) -> AlgoConfig:
    """The algorithm's config for `task` (Table 1 values where the algorithm uses them) with `overrides`
    applied; every value is checked (ValueError '<Config>.<field>: <reason>')."""
    return config_class(algorithm).for_task(task, **dict(overrides or {}))


def replace_checked(cfg: Any, overrides: Mapping[str, Any]) -> Any:
    """dataclasses.replace with a clear error for unknown fields (the result is validated)."""
    return _build(type(cfg), {**{f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg) if f.init}, **overrides})


def parse_overrides(algorithm: str, task: str, items: list[str] | Mapping[str, Any]) -> dict[str, Any]:
    """Overrides of the algorithm config of (algorithm, task) from FIELD=VALUE strings (or a mapping),
    each converted to its field's type and checked (ValueError '<Config>.<field>: <reason>')."""
    cls = config_class(algorithm)
    task_spec(task)
    pairs = items.items() if isinstance(items, Mapping) else (split_assignment(i) for i in items)
    return {key: check_field(cls, key, value) for key, value in pairs}


# ---- baselines other than SAC (docs/baselines.md) ----------------------------------------------------


@dataclass
class OnPolicyConfig(AlgoConfig):
    """Shared by GAIL, POfD and POfD+BC: rollouts of the current policy, GAE(lambda), TRPO or PPO."""

    compile: bool = False
    """Off by default here: the on-policy updates have no one-graph form (compile=true wraps their update in
    torch.compile as dynamo splits it)."""
    rollout_steps: int = ranged(1000, 1)
    """Appendix D: state-action pairs collected per iteration (1000; 5000 for Ant and Humanoid)."""
    policy_optimizer: str = chosen("trpo", ("trpo", "ppo"))
    """'trpo' (the GAIL code the paper ran) or 'ppo' (clipped surrogate)."""
    gae_lambda: float = ranged(0.97, 0.0, 1.0)
    """GAE(lambda) of the advantages (0.97 as in the GAIL code)."""
    norm_adv: bool = True
    """Standardise the advantages over the rollout before the policy step."""
    value_norm: bool = True
    """V regresses on value targets standardised by the running mean/std of all targets so far, and its
    output is de-standardised for GAE (interpretation: without it POfD's value fit fell behind on
    Pendulum-v1, whose returns grow to -1000, and TRPO followed bad advantages; docs/baselines.md)."""
    obs_norm: bool = True
    """pi, V and D see states standardised by running mean/std filters (clipped to +-10).
    The statistics are state: saved in checkpoints, and the policy's travel with its weights to the actors
    (interpretation, as in the GAIL/TRPO reference code; without it TRPO's step was NaN on Humanoid's unscaled
    states; docs/baselines.md)."""
    max_kl: float = ranged(0.01, 0.0, low_open=True)
    """TRPO: trust region radius delta on the mean KL(pi_old || pi) (the GAIL code's 0.01)."""
    cg_iters: int = ranged(10, 1)
    """TRPO: conjugate-gradient iterations for F x = g."""
    cg_damping: float = 0.1
    """TRPO: damping added to the Fisher-vector product."""
    line_search_steps: int = ranged(10, 1)
    """TRPO: backtracking fractions 1, 1/2, ..., 1/2^(n-1) of the full natural step."""
    ppo_epochs: int = 10
    """PPO: epochs over the rollout per iteration."""
    clip_coef: float = 0.2
    """PPO: ratio clip epsilon."""
    max_grad_norm: float = ranged(0.5, 0.0, low_open=True)
    """PPO: gradient-norm clip of the policy and value steps."""
    ent_coef: float = 0.0
    """Entropy bonus weight (GAIL's lambda, POfD's lambda_2); the pre-tanh Gaussian's entropy."""
    value_epochs: int = 5
    """Epochs of value regression on the GAE returns per iteration."""
    batch_size: int = ranged(64, 1)
    """Minibatch size of the value regression and of PPO's epochs."""
    disc_hidden: tuple[int, ...] = (100, 100)
    """Occupancy discriminator D(s, a) hidden layers (the GAIL code's 100x100)."""
    disc_epochs: int = 1
    """Discriminator epochs over the rollout per iteration (each minibatch against as many expert pairs)."""
    disc_batch_size: int = ranged(250, 1)
    """Discriminator minibatch (policy pairs; the same number of expert pairs)."""
    warmup_steps: int = 0
    """No uniform-random warm-up: every transition of a rollout must come from the current policy."""
    replay_size: int = 0
    """Unused by on-policy algorithms: they keep only the current rollout (rollout_steps transitions)."""

    @classmethod
    def task_defaults(cls, spec: TaskSpec) -> dict[str, Any]:
        """Appendix D's rollout size of the task (1000 when not listed); batch_size is a minibatch, not Table 1's."""
        return {"rollout_steps": spec.rollout_steps}


@dataclass
class GAILConfig(OnPolicyConfig):
    """GAIL (Ho & Ermon 2016): policy reward -log D(s, a) from the occupancy discriminator; no env reward."""


@dataclass
class POfDConfig(OnPolicyConfig):
    """POfD (Kang et al. 2018): env reward reshaped as r - lambda1 * log D(s, a)."""

    lambda1: float = 0.1
    """Initial weight lambda1 of the occupancy-matching term (reward bonus -lambda1 log D)."""
    lambda1_decay: float = ranged(0.99, 0.0, 1.0)
    """lambda1 is multiplied by this after every iteration (interpretation of POfD's decaying lambda1)."""
    lambda1_min: float = 0.0
    """Floor of the decayed lambda1."""
    bc_weight: float = 0.0
    """Weight of the behaviour-cloning loss -log pi(a_E|s_E) (0 for POfD; see POfDBCConfig)."""
    bc_batch_size: int = ranged(1000, 1)
    """Demonstration pairs per BC term (TRPO: one sample per iteration; PPO: per minibatch, batch_size)."""


@dataclass
class POfDBCConfig(POfDConfig):
    """POfD+BC (Section 5.1): POfD plus an augmented behaviour-cloning loss on D_E."""

    bc_weight: float = 0.1
    """Weight of the behaviour-cloning loss -log pi(a_E|s_E), added to the policy loss."""


@dataclass
class DDPGfDConfig(AlgoConfig):
    """DDPGfD (Vecerik et al. 2017): DDPG with D_E kept in a prioritised replay, 1-step + n-step losses."""

    n_step: int = ranged(10, 1)
    """n of the n-step return (DQfD's 10; Vecerik et al. mix 1-step and n-step losses)."""
    n_step_loss_weight: float = 1.0
    """lambda_1: weight of the n-step TD loss beside the 1-step loss."""
    critic_l2: float = 1e-5
    """lambda_2: L2 weight on the critic's weight matrices (sum of squares)."""
    actor_l2: float = 1e-5
    """L2 weight on the actor's weight matrices (sum of squares)."""
    per_alpha: float = 0.6
    """Prioritised replay: sampling probability proportional to p^alpha (Schaul et al. 2016)."""
    per_beta0: float = ranged(0.4, 0.0, 1.0)
    """Importance-sampling exponent at the start, annealed linearly to 1."""
    per_beta_updates: int = 100_000
    """Updates over which beta goes from per_beta0 to 1."""
    per_eps: float = 1e-3
    """epsilon: priority p = |delta| + epsilon for agent transitions."""
    per_eps_demo: float = 0.1
    """epsilon_D: extra priority of demonstration transitions, p = |delta| + epsilon + epsilon_D."""
    pretrain_updates: int = 0
    """Updates on the demonstrations alone before the first RL update (0: none)."""
    warmup_steps: int = 0
    """No random warm-up: updates start once the replay (demonstrations included) holds a batch."""


@dataclass
class RLPDConfig(SACConfig):
    """RLPD (Ball et al. 2023, "Efficient Online Reinforcement Learning with Offline Data"): SAC with symmetric
    sampling of D_E (with its recorded delayed rewards) and the online replay, a LayerNorm critic ensemble whose
    target is the min over a random subset, and a high update-to-data ratio. Defaults: the published recipe, as
    the paper's recipe for the locomotion tasks sets it; docs/baselines.md, "RLPD"."""

    updates_per_step: int = ranged(20, 0, 1000)
    """K, critic updates per environment step: the update-to-data ratio, 20 (the recipe's
    --utd_ratio=20); Section 5.1's K is 1. The study's rlpd_utd<k> methods run it lower."""
    n_critics: int = ranged(10, 1, 1000)
    """Q networks in the critic ensemble (the recipe's 10)."""
    critic_subset: int = ranged(2, 1, 1000)
    """Members of the target ensemble drawn at random (without replacement) for each critic update; the target is
    their min (the recipe's 2). Must not exceed n_critics."""
    critic_layer_norm: bool = True
    """LayerNorm after every hidden layer of each Q, before the ReLU (the recipe's). This
    project's LayerNorm has no affine scale and shift (networks.QEnsemble); the recipe's LayerNorm
    has them."""
    offline_ratio: float = ranged(0.5, 0.0, 1.0)
    """Share of each critic/actor batch drawn from D_E (its recorded, delayed rewards), the rest from the online
    replay D: 0.5 is symmetric sampling (the recipe's: 128 + 128 of a 256 batch)."""
    backup_entropy: bool = True
    """Soft target: -gamma (1 - d) alpha log pi(a'|s') in the critic's target (the recipe's, on for locomotion,
    its default and its locomotion setting; its AntMaze and Adroit commands turn it off)."""
    target_entropy_scale: float = ranged(0.5, 0.0)
    """The temperature is tuned towards target entropy -target_entropy_scale * |A|: 0.5, the recipe's
    (-|A| / 2); SAC's -|A| is 1.0."""
    autotune_entropy: bool = True
    """Learn the temperature (the recipe always does: loss alpha * (H - target), H the actor step's entropy)."""
    actor_update_interval: int = ranged(0, 0)
    """One actor and one temperature step per this many critic updates, on the batch of the last of them, through
    the critic after it; 0 (the default) is updates_per_step: the recipe takes one actor step per UTD cycle of
    K critic steps."""
    warmup_steps: int = 5000
    """Uniform random actions, no updates, for this many steps (the recipe's 5000)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.critic_subset > self.n_critics:
            raise ValueError(
                f"RLPDConfig.critic_subset: {self.critic_subset} members drawn from an ensemble of "
                f"n_critics={self.n_critics}; at most n_critics"
            )


CONFIGS: dict[str, type[AlgoConfig]] = {
    "dac": DACConfig,
    "dac_plus": DACPlusConfig,
    "sac": SACConfig,
    "gail": GAILConfig,
    "pofd": POfDConfig,
    "pofd_bc": POfDBCConfig,
    "ddpgfd": DDPGfDConfig,
    "rlpd": RLPDConfig,
}
"""Algorithm name -> its config class (dac_ros.algos.ALGORITHMS holds the algorithms of the same names)."""
