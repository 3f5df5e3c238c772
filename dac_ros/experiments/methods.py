"""The study's methods, one record each (`Method`): the algorithm and its config overrides, the kind (which
figure and table it belongs to), its cost tier, its colour and its label. The tables the study and the plots read
(`METHODS`, `FIG1_METHODS`, `ABLATIONS`, `VARIANTS`, `SCREENING`, `MODERN`, `COST_TIER`, `COLORS`, `LABELS`) are
derived from `CATALOGUE`, so a new method is one entry here (docs/study.md, "Variants")."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

KINDS = ("fig1", "ablation", "variant", "screening", "modern")
"""fig1: the paper's six methods of Fig. 1 (`--methods all`, ranked); ablation: Fig. 2's DAC ablations (`--methods
all`, on --ablation-tasks); variant and screening: labelled variants, run only when named, drawn in variants.png
beside the method each changes, listed, never ranked; modern: ranked beside the six, run only when named."""


@dataclass(frozen=True)
class Method:
    """One method of the study."""

    name: str
    algorithm: str
    """dac_ros.algos.ALGORITHMS key."""
    kind: str
    """One of KINDS."""
    cost: int
    """Cost per environment step, cheapest first (--order cheap-first): 0 on-policy (one update per rollout),
    1 SAC/DDPGfD, 2 DAC (four networks and a discriminator), 3 RLPD (ten critics, several updates per step)."""
    color: str
    label: str
    overrides: dict[str, Any] = field(default_factory=dict)
    """Algorithm config overrides (config.config_for's)."""

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"method {self.name}: kind {self.kind!r} is not one of {', '.join(KINDS)}")


ELP = {"exact_log_pi": True}
"""The screening's base: dac_exact_log_pi, the variant measured to hold the policy's std."""

CATALOGUE: tuple[Method, ...] = (
    # Fig. 1 (DAC blue as in the paper; the baselines in fixed colours so that figures are comparable)
    Method("dac", "dac", "fig1", 2, "#1f77b4", "DAC"),
    Method("sac", "sac", "fig1", 1, "#ff7f0e", "SAC"),
    Method("gail", "gail", "fig1", 0, "#2ca02c", "GAIL"),
    Method("pofd", "pofd", "fig1", 0, "#d62728", "POfD"),
    Method("pofd_bc", "pofd_bc", "fig1", 0, "#9467bd", "POfD+BC"),
    Method("ddpgfd", "ddpgfd", "fig1", 1, "#8c564b", "DDPGfD"),
    # Fig. 2: DAC with one KL term removed
    Method("dac_no_kl_reward", "dac", "ablation", 2, "#17becf", "DAC w/o KL reward", {"use_kl_reward": False}),
    Method(
        "dac_no_kl_policy", "dac", "ablation", 2, "#e377c2", "DAC w/o KL policy loss", {"use_kl_policy_loss": False}
    ),
    # labelled variants: against the collapse of the policy's std that Eq. 13 alone lets happen (docs/algorithm.md
    # "Policy std"), against the support estimate that scores nearly every state as demonstrated ("Support estimator
    # inputs"), and DDPGfD with 1-step returns (does its lead come from a 10-step return across the N = 10 delay?)
    Method("dac_policy_reg", "dac", "variant", 2, "#7f7f7f", "DAC + policy_reg 1e-3 (variant)", {"policy_reg": 1e-3}),
    Method("dac_exact_log_pi", "dac", "variant", 2, "#bcbd22", "DAC + exact log pi gradient (variant)", ELP),
    Method(
        "dac_exact_log_pi_mu_x10",
        "dac",
        "variant",
        2,
        "#000000",
        "DAC + exact log pi gradient, 10x mu (variant)",
        {**ELP, "mu_factor": 10.0},
    ),
    Method("ddpgfd_n1", "ddpgfd", "variant", 1, "#c49c94", "DDPGfD, 1-step returns (variant)", {"n_step": 1}),
    # the screening of DAC's switches (docs/algorithm.md, "DAC+: the switches"): one at a time on top of ELP, and
    # the std switch disc_form=log_pi_e against ELP itself
    Method(
        "dac_elp_n10", "dac", "screening", 2, "#08306b", "DAC+elp, 10-step Q target (screening)", {**ELP, "n_step": 10}
    ),
    Method(
        "dac_elp_demo50",
        "dac",
        "screening",
        2,
        "#d95f02",
        "DAC+elp, D_E in half the batch (screening)",
        {**ELP, "demo_batch_fraction": 0.5},
    ),
    Method(
        "dac_elp_ln",
        "dac",
        "screening",
        2,
        "#6baed6",
        "DAC+elp, LayerNorm critics (screening)",
        {**ELP, "critic_layer_norm": True},
    ),
    Method(
        "dac_elp_gp10",
        "dac",
        "screening",
        2,
        "#9ecae1",
        "DAC+elp, D gradient penalty 10 (screening)",
        {**ELP, "disc_grad_penalty": 10.0},
    ),
    Method(
        "dac_elp_warm1k",
        "dac",
        "screening",
        2,
        "#4292c6",
        "DAC+elp, 1k warm-up (screening)",
        {**ELP, "warmup_steps": 1000},
    ),
    Method(
        "dac_lpe", "dac", "screening", 2, "#41ab5d", "DAC, D estimates log pi_E (screening)", {"disc_form": "log_pi_e"}
    ),
    # the screening's second round: dac_elp_demo50, the one switch that lifted DAC on Hopper-v5, with each other
    # switch on top (DDPGfD's critic data in full: D_E's delayed rewards with returns across the delay)
    Method(
        "dac_elp_demo50_n10",
        "dac",
        "screening",
        2,
        "#a63603",
        "DAC+elp, D_E in half the batch, 10-step Q target (screening)",
        {**ELP, "demo_batch_fraction": 0.5, "n_step": 10},
    ),
    Method(
        "dac_elp_demo50_ln",
        "dac",
        "screening",
        2,
        "#fd8d3c",
        "DAC+elp, D_E in half the batch, LayerNorm critics (screening)",
        {**ELP, "demo_batch_fraction": 0.5, "critic_layer_norm": True},
    ),
    Method(
        "dac_elp_demo50_warm1k",
        "dac",
        "screening",
        2,
        "#fdd0a2",
        "DAC+elp, D_E in half the batch, 1k warm-up (screening)",
        {**ELP, "demo_batch_fraction": 0.5, "warmup_steps": 1000},
    ),
    Method(
        "dac_elp_demo50_n10_ln",
        "dac",
        "screening",
        2,
        "#7f2704",
        "DAC+elp, D_E in half the batch, 10-step Q target, LayerNorm critics (screening)",
        {**ELP, "demo_batch_fraction": 0.5, "n_step": 10, "critic_layer_norm": True},
    ),
    Method(
        "dac_elp_demo50_n10_ln_gp10",
        "dac",
        "screening",
        2,
        "#3f007d",
        "DAC+elp, D_E in half the batch, 10-step Q target, LayerNorm critics, D gradient penalty 10 (screening)",
        {**ELP, "demo_batch_fraction": 0.5, "n_step": 10, "critic_layer_norm": True, "disc_grad_penalty": 10.0},
    ),
    Method(
        "dac_lpe_demo50",
        "dac",
        "screening",
        2,
        "#006d2c",
        "DAC, D estimates log pi_E, D_E in half the batch (screening)",
        {"disc_form": "log_pi_e", "demo_batch_fraction": 0.5},
    ),
    # (dac_elp_demo50_n10_ln_gp10: DAC+'s four switches and the gradient penalty, against Humanoid-v5's
    # discriminator that separates the agent from D_E outright)
    # the modern anchor (docs/baselines.md "RLPD"); rlpd_utd5 at update-to-data ratio 5, for machines where the
    # published ratio of 20 is beyond the study's compute
    Method("dac_plus", "dac_plus", "modern", 2, "#000000", "DAC+"),
    # DAC+ evaluated with a Polyak average of its policy (window about 1000 updates): against the churn of the
    # evaluated policy between evaluations on Hopper-v5 (training unchanged, so seed for seed the same run as dac_plus)
    Method(
        "dac_plus_evalavg1k",
        "dac_plus",
        "screening",
        2,
        "#525252",
        "DAC+, evaluated with the policy's Polyak average, tau 1e-3 (screening)",
        {"eval_policy_tau": 1e-3},
    ),
    # DAC+ with its KL terms faded from 1 to 0.1 over the first 50k updates: against an anchor to pi_E, which may be
    # what holds DAC+ near the demonstrator's return on Walker2d-v5 from 40k to 100k, where DDPGfD passes it
    Method(
        "dac_plus_kldecay",
        "dac_plus",
        "screening",
        2,
        "#969696",
        "DAC+, KL terms weighted 1 to 0.1 over 50k updates (screening)",
        {"kl_decay_updates": 50_000, "kl_final_weight": 0.1},
    ),
    Method("rlpd", "rlpd", "modern", 3, "#ff1493", "RLPD"),
    Method("rlpd_utd5", "rlpd", "modern", 3, "#ffa0d0", "RLPD, UTD 5", {"updates_per_step": 5}),
)


def _of(*kinds: str) -> tuple[str, ...]:
    return tuple(m.name for m in CATALOGUE if m.kind in kinds)


BY_NAME: dict[str, Method] = {m.name: m for m in CATALOGUE}
METHODS: dict[str, tuple[str, dict[str, Any]]] = {m.name: (m.algorithm, dict(m.overrides)) for m in CATALOGUE}
"""method name -> (algorithm, algo overrides)."""
FIG1_METHODS = _of("fig1")
ABLATIONS = _of("ablation")
SCREENING = _of("screening")
VARIANTS = _of("variant", "screening")
"""Labelled variants, never the default and not in `--methods all` (named to run)."""
MODERN = _of("modern")
COST_TIER = {m.name: m.cost for m in CATALOGUE}
COLORS = {m.name: m.color for m in CATALOGUE}
LABELS = {m.name: m.label for m in CATALOGUE}
