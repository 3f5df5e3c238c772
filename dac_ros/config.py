"""Typed hyperparameters: Section 5.1 defaults and the per-task values of Table 1.

Every field has a one-line docstring. ROS parameters (`--ros-args -p name:=value`, `--params-file`)
map onto the same fields by name (see `dac_ros.ros.params`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class TaskSpec:
    """One of the paper's five sparse tasks (Table 1, Section 5.1)."""

    env_id: str
    """Gymnasium id (today's -v5 stands in for the paper's -v1)."""
    alpha: float
    """Table 1: extrinsic reward scale coefficient."""
    mu: float
    """Table 1: temperature of the support estimate (Eq. 15)."""
    M: float
    """Table 1: practical upper bound of the augmented reward."""
    batch_size: int
    """Table 1: samples per policy update."""
    demo_quality: float
    """Table 1: mean return of the demonstration trajectories."""
    demo_trajectories: int
    """Section 5.1: number of expert trajectories (240 for Humanoid, 25 otherwise)."""


TASKS: dict[str, TaskSpec] = {
    "Hopper-v5": TaskSpec("Hopper-v5", 2.0, 100.0, 1.5, 256, 2648.0, 25),
    "HalfCheetah-v5": TaskSpec("HalfCheetah-v5", 1.0, 10.0, 1.5, 256, 4478.0, 25),
    "Walker2d-v5": TaskSpec("Walker2d-v5", 0.5, 10.0, 1.5, 256, 2431.0, 25),
    "Ant-v5": TaskSpec("Ant-v5", 0.5, 100.0, 1.5, 256, 1923.0, 25),
    "Humanoid-v5": TaskSpec("Humanoid-v5", 0.5, 1.0, 1.5, 256, 4647.0, 240),
}

# Small task for tests and smoke runs; not one of the paper's tasks (Table 1 values are Hopper's).
TEST_TASKS: dict[str, TaskSpec] = {
    "Pendulum-v1": TaskSpec("Pendulum-v1", 1.0, 10.0, 1.5, 256, -150.0, 10),
    "InvertedPendulum-v5": TaskSpec("InvertedPendulum-v5", 1.0, 10.0, 1.5, 256, 1000.0, 10),
}


def task_spec(name: str) -> TaskSpec:
    """The TaskSpec of `name`; a ValueError naming the known tasks otherwise."""
    if name in TASKS:
        return TASKS[name]
    if name in TEST_TASKS:
        return TEST_TASKS[name]
    known = ", ".join([*TASKS, *TEST_TASKS])
    raise ValueError(f"unknown task {name!r}; known tasks: {known}")


@dataclass
class AlgoConfig:
    """Hyperparameters shared by every algorithm of the project (Section 5.1)."""

    hidden: tuple[int, ...] = (256, 256)
    """Section 5.1: two hidden layers of 256 units, ReLU."""
    lr: float = 3e-4
    """Section 5.1: Adam learning rate for all networks."""
    gamma: float = 0.99
    """Discount (the paper does not state it; 0.99 as in the SAC code it builds on)."""
    tau: float = 0.005
    """Polyak rate of the target networks (not stated in the paper; SAC's value)."""
    batch_size: int = 256
    """Table 1: batch size."""
    updates_per_step: int = 1
    """Section 5.1: K, gradient updates per environment step."""
    warmup_steps: int = 5000
    """Uniform random actions before training starts (not stated in the paper)."""
    replay_size: int = 1_000_000
    """Replay buffer capacity."""
    device: str = "auto"
    """'auto' (CUDA when present), 'cpu' or 'cuda'."""


@dataclass
class SACConfig(AlgoConfig):
    """Soft Actor-Critic (Haarnoja et al. 2018, with automatic temperature)."""

    init_entropy_coef: float = 1.0
    """Initial entropy temperature."""
    autotune_entropy: bool = True
    """Learn the temperature towards target entropy -|A|."""
    target_update_interval: int = 1
    """Updates between target network Polyak steps."""


@dataclass
class DACConfig(AlgoConfig):
    """Demonstration Actor Critic (Section 4.2, Algorithm 1, Table 1)."""

    alpha: float = 2.0
    """Table 1: extrinsic reward scale coefficient (multiplies r in the Q target, Eq. 10)."""
    mu: float = 100.0
    """Table 1: temperature of the support estimate exp(-mu * err), Eq. 15."""
    M: float = 1.5
    """Table 1: upper bound of the augmented reward; the reward is clipped to (0, M) (Appendix D)."""
    twin_q: bool = True
    """Two Q networks, min taken in Eq. 9 and Eq. 13 (as the SAC code DAC builds on); False: one Q."""
    disc_hidden: tuple[int, ...] = (256, 256)
    """Discriminator D_w(s, a) hidden layers."""
    disc_updates_per_step: int = 1
    """Discriminator updates per inner iteration k (Algorithm 1 line 6)."""
    rnd_hidden: tuple[int, ...] = (256, 256)
    """Hidden layers of the RND label and predictor networks (Eq. 14)."""
    rnd_output_dim: int = 1
    """RND output size; the paper's f maps a state to a scalar."""
    rnd_epochs: int = 200
    """Epochs of predictor training on the demonstration states before RL starts (Eq. 14)."""
    rnd_normalize: bool = True
    """Standardise states with demonstration mean/std before RND (paper silent; scale-invariance)."""
    policy_reg: float = 0.0
    """Weight of 0.5 (mean(log_std^2) + mean(mean^2)) of the pre-tanh Gaussian added to Eq. 13: the
    regulariser (1e-3) of the SAC code that DAC's V/Q/V-target structure follows (Haarnoja et al.'s
    implementation; the paper is silent). 0 is Eq. 13 as written; docs/algorithm.md, "Policy std"."""
    entropy_outside_support: float = 0.0
    """Entropy bonus weight on states outside the support (paper: none; Eq. 9/13 have no such term)."""
    use_kl_reward: bool = True
    """Ablation (Fig. 2): False removes the KL augmented reward from the V target (Eq. 9)."""
    use_kl_policy_loss: bool = True
    """Ablation (Fig. 2): False removes the direct KL term from the policy loss (Eq. 13)."""
    disc_logit_clip: float = 20.0
    """|log D/(1-D)| clip inside the policy loss to keep gradients finite (numerical guard)."""

    @classmethod
    def for_task(cls, task: str, **overrides: Any) -> DACConfig:
        """Table 1 values of `task` (alpha, mu, M, batch) with `overrides` applied."""
        spec = task_spec(task)
        base = dict(alpha=spec.alpha, mu=spec.mu, M=spec.M, batch_size=spec.batch_size)
        base.update(overrides)
        return cls(**base)


@dataclass
class RunConfig:
    """What a training run does around the algorithm: task, seed, evaluation, publishing."""

    task: str = "Hopper-v5"
    """Gymnasium task id."""
    algorithm: str = "dac"
    """dac, sac, ... (see dac_ros.algos.ALGORITHMS)."""
    seed: int = 0
    """Seed of everything (environment, networks, sampling)."""
    total_steps: int = 100_000
    """Environment steps of training."""
    reward_delay: int = 10
    """N: delayed reward window (Section 5.1); 0 or 1 gives the dense reward."""
    eval_interval: int = 10_000
    """Section 5.1: evaluate every this many environment steps."""
    eval_episodes: int = 10
    """Section 5.1: episodes per evaluation."""
    weights_interval: int = 1
    """W: emit policy weights every W updates."""
    demos: str = ""
    """Demonstration bag (directory or .mcap) or .npz; empty for none."""
    demo_trajectories: int = 0
    """Use at most this many demonstration trajectories (0 = all)."""
    checkpoint_dir: str = ""
    """Directory for checkpoints; empty disables checkpointing."""
    checkpoint_interval: int = 50_000
    """Environment steps between checkpoints."""
    results: str = ""
    """CSV file the evaluation rows are appended to; empty disables."""
    algo: dict[str, Any] = field(default_factory=dict)
    """Overrides of the algorithm config fields."""


def config_for(algorithm: str, task: str, overrides: dict[str, Any] | None = None) -> AlgoConfig:
    """The algorithm's config for `task` with Table 1 values where the algorithm uses them."""
    from dac_ros.algos import ALGORITHMS

    if algorithm not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algorithm!r}; known: {', '.join(sorted(ALGORITHMS))}")
    cls = ALGORITHMS[algorithm].config_cls
    overrides = dict(overrides or {})
    if hasattr(cls, "for_task"):
        return cls.for_task(task, **overrides)
    spec = task_spec(task)
    overrides.setdefault("batch_size", spec.batch_size)
    return replace_checked(cls(), overrides)


def replace_checked(cfg: Any, overrides: dict[str, Any]) -> Any:
    """dataclasses.replace with a clear error for unknown fields."""
    names = {f.name for f in dataclasses.fields(cfg)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ValueError(f"{type(cfg).__name__} has no field(s) {unknown}; fields: {sorted(names)}")
    return dataclasses.replace(cfg, **overrides)


# ---- baselines other than SAC (docs/baselines.md) ----------------------------------------------------

ONPOLICY_ROLLOUT_STEPS: dict[str, int] = {
    "Hopper-v5": 1000, "HalfCheetah-v5": 1000, "Walker2d-v5": 1000, "Ant-v5": 5000, "Humanoid-v5": 5000,
}
"""Appendix D: state-action pairs per on-policy iteration (GAIL's batch, reduced from 50000 after Jeon et
al. 2018); POfD and POfD+BC use the same. Tasks not listed use 1000."""


@dataclass
class OnPolicyConfig(AlgoConfig):
    """Shared by GAIL, POfD and POfD+BC: rollouts of the current policy, GAE(lambda), TRPO or PPO."""

    rollout_steps: int = 1000
    """Appendix D: state-action pairs collected per iteration (1000; 5000 for Ant and Humanoid)."""
    policy_optimizer: str = "trpo"
    """'trpo' (the GAIL code the paper ran) or 'ppo' (clipped surrogate)."""
    gae_lambda: float = 0.97
    """GAE(lambda) of the advantages (0.97 as in the GAIL code)."""
    norm_adv: bool = True
    """Standardise the advantages over the rollout before the policy step."""
    value_norm: bool = True
    """V regresses on value targets standardised by the running mean/std of all targets so far, and its
    output is de-standardised for GAE (interpretation: without it POfD's value fit fell behind on
    Pendulum-v1, whose returns grow to -1000, and TRPO followed bad advantages; docs/baselines.md)."""
    max_kl: float = 0.01
    """TRPO: trust region radius delta on the mean KL(pi_old || pi) (the GAIL code's 0.01)."""
    cg_iters: int = 10
    """TRPO: conjugate-gradient iterations for F x = g."""
    cg_damping: float = 0.1
    """TRPO: damping added to the Fisher-vector product."""
    line_search_steps: int = 10
    """TRPO: backtracking fractions 1, 1/2, ..., 1/2^(n-1) of the full natural step."""
    ppo_epochs: int = 10
    """PPO: epochs over the rollout per iteration."""
    clip_coef: float = 0.2
    """PPO: ratio clip epsilon."""
    max_grad_norm: float = 0.5
    """PPO: gradient-norm clip of the policy and value steps."""
    ent_coef: float = 0.0
    """Entropy bonus weight (GAIL's lambda, POfD's lambda_2); the pre-tanh Gaussian's entropy."""
    value_epochs: int = 5
    """Epochs of value regression on the GAE returns per iteration."""
    batch_size: int = 64
    """Minibatch size of the value regression and of PPO's epochs."""
    disc_hidden: tuple[int, ...] = (100, 100)
    """Occupancy discriminator D(s, a) hidden layers (the GAIL code's 100x100)."""
    disc_epochs: int = 1
    """Discriminator epochs over the rollout per iteration (each minibatch against as many expert pairs)."""
    disc_batch_size: int = 250
    """Discriminator minibatch (policy pairs; the same number of expert pairs)."""
    warmup_steps: int = 0
    """No uniform-random warm-up: every transition of a rollout must come from the current policy."""
    replay_size: int = 0
    """Unused by on-policy algorithms: they keep only the current rollout (rollout_steps transitions)."""

    @classmethod
    def for_task(cls, task: str, **overrides: Any) -> OnPolicyConfig:
        """Appendix D's rollout size of `task` (1000 when not listed) with `overrides` applied."""
        task_spec(task)
        base: dict[str, Any] = {"rollout_steps": ONPOLICY_ROLLOUT_STEPS.get(task, 1000)}
        base.update(overrides)
        return replace_checked(cls(), base)


@dataclass
class GAILConfig(OnPolicyConfig):
    """GAIL (Ho & Ermon 2016): policy reward -log D(s, a) from the occupancy discriminator; no env reward."""


@dataclass
class POfDConfig(OnPolicyConfig):
    """POfD (Kang et al. 2018): env reward reshaped as r - lambda1 * log D(s, a)."""

    lambda1: float = 0.1
    """Initial weight lambda1 of the occupancy-matching term (reward bonus -lambda1 log D)."""
    lambda1_decay: float = 0.99
    """lambda1 is multiplied by this after every iteration (interpretation of POfD's decaying lambda1)."""
    lambda1_min: float = 0.0
    """Floor of the decayed lambda1."""
    bc_weight: float = 0.0
    """Weight of the behaviour-cloning loss -log pi(a_E|s_E) (0 for POfD; see POfDBCConfig)."""
    bc_batch_size: int = 1000
    """Demonstration pairs per BC term (TRPO: one sample per iteration; PPO: per minibatch, batch_size)."""


@dataclass
class POfDBCConfig(POfDConfig):
    """POfD+BC (Section 5.1): POfD plus an augmented behaviour-cloning loss on D_E."""

    bc_weight: float = 0.1
    """Weight of the behaviour-cloning loss -log pi(a_E|s_E), added to the policy loss."""


@dataclass
class DDPGfDConfig(AlgoConfig):
    """DDPGfD (Vecerik et al. 2017): DDPG with D_E kept in a prioritised replay, 1-step + n-step losses."""

    n_step: int = 10
    """n of the n-step return (DQfD's 10; Vecerik et al. mix 1-step and n-step losses)."""
    n_step_loss_weight: float = 1.0
    """lambda_1: weight of the n-step TD loss beside the 1-step loss."""
    critic_l2: float = 1e-5
    """lambda_2: L2 weight on the critic's weight matrices (sum of squares)."""
    actor_l2: float = 1e-5
    """L2 weight on the actor's weight matrices (sum of squares)."""
    per_alpha: float = 0.6
    """Prioritised replay: sampling probability proportional to p^alpha (Schaul et al. 2016)."""
    per_beta0: float = 0.4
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
