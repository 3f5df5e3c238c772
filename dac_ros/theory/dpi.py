"""Demonstration Policy Iteration (DPI, Section 4.1) on finite MDPs, computed exactly with numpy.

This module is the tabular theory of the paper, checked numerically (tests in `tests/test_dpi.py`,
derivations and findings in `docs/dpi.md`). Notation follows the paper:

* `FiniteMDP` holds P(s'|s,a) as an [S, A, S] array, r(s,a) as [S, A], gamma and p0.
* A policy is an [S, A] array of action probabilities; `pi_E` is the expert of Assumption 1
  (min_a pi_E(a|s) >= delta > 0) and `support` is the boolean vector 1[s in supp rho_E].
* `kl_reward` is the policy-dependent KL augmented reward 1[s in supp] (M - KL(pi(.|s) || pi_E(.|s)))
  of Eq. 3, with M = log|A| + log(1/delta) (Appendix C.1).
* `demonstration_bellman_backup` is T^pi (Eq. 6-7), iterated in `evaluate_policy_iterative` (Lemma 1)
  and solved exactly in `evaluate_policy_exact` (Eq. 20-21).
* `improve_policy` is the Eq. 8 step in closed form: pi'(a|s) ∝ pi_E(a|s) exp(Q(s,a)) on the support,
  greedy (one-hot on argmax Q) off it.
* `demonstration_policy_iteration` alternates the two (Theorem 1); `demonstration_value_iteration`
  is an independent check through the demonstration optimal Bellman operator.
* `objective_J` is Eq. 16/17 through the occupancy measure of Eq. 2; `original_return` is eta of Eq. 1.
* `appendix_b_*` measure the optimal-policy invariance claim of Appendix B; `main()` prints the table
  (`python -m dac_ros.theory.dpi`).

No torch, no rclpy: numpy only.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

Array = np.ndarray

__all__ = [
    "DPIResult",
    "FiniteMDP",
    "InvarianceRow",
    "appendix_b_restricted_support",
    "appendix_b_soft_optimal_expert",
    "appendix_b_suboptimal_expert",
    "augmented_reward",
    "chain_mdp",
    "demonstration_bellman_backup",
    "demonstration_optimal_backup",
    "demonstration_policy_iteration",
    "demonstration_value_from_q",
    "demonstration_value_iteration",
    "evaluate_policy_exact",
    "evaluate_policy_iterative",
    "improve_policy",
    "improvement_objective",
    "invariance_row",
    "kl",
    "kl_bound_M",
    "kl_reward",
    "objective_J",
    "occupancy_measure",
    "one_hot_policy",
    "optimal_policy_original",
    "original_return",
    "policy_evaluation_iterates",
    "policy_transition",
    "random_deterministic_policy",
    "random_expert",
    "random_mdp",
    "random_policy",
    "soften_policy",
    "support_from_mask",
    "support_from_occupancy",
    "support_indicator",
]


# --------------------------------------------------------------------------------------------------
# The MDP and its random generators
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FiniteMDP:
    """A finite MDP <S, A, P, r, gamma> with initial distribution p0 (Section 3.1)."""

    P: Array
    """Transition probabilities P[s, a, s'] = P(s'|s, a), shape [S, A, S]."""
    r: Array
    """Extrinsic reward r[s, a], shape [S, A]."""
    gamma: float
    """Discount factor in (0, 1)."""
    p0: Array
    """Initial state distribution, shape [S]."""

    def __post_init__(self) -> None:
        P = np.asarray(self.P, dtype=float)
        r = np.asarray(self.r, dtype=float)
        p0 = np.asarray(self.p0, dtype=float)
        if P.ndim != 3 or P.shape[0] != P.shape[2]:
            raise ValueError(f"P must have shape [S, A, S], got {P.shape}")
        n_states, n_actions, _ = P.shape
        if r.shape != (n_states, n_actions):
            raise ValueError(f"r must have shape {(n_states, n_actions)}, got {r.shape}")
        if p0.shape != (n_states,):
            raise ValueError(f"p0 must have shape {(n_states,)}, got {p0.shape}")
        if np.any(P < 0) or not np.allclose(P.sum(axis=2), 1.0, atol=1e-10):
            raise ValueError("each P[s, a, :] must be a probability distribution")
        if np.any(p0 < 0) or not np.isclose(p0.sum(), 1.0, atol=1e-10):
            raise ValueError("p0 must be a probability distribution")
        if not 0.0 < self.gamma < 1.0:
            raise ValueError(f"gamma must lie in (0, 1), got {self.gamma}")
        object.__setattr__(self, "P", P)
        object.__setattr__(self, "r", r)
        object.__setattr__(self, "p0", p0)

    @property
    def n_states(self) -> int:
        return int(self.P.shape[0])

    @property
    def n_actions(self) -> int:
        return int(self.P.shape[1])

    def with_p0(self, p0: Array) -> FiniteMDP:
        """The same MDP started from another initial distribution."""
        return dataclasses.replace(self, p0=np.asarray(p0, dtype=float))


def random_mdp(
    n_states: int,
    n_actions: int,
    rng: np.random.Generator,
    *,
    gamma: float = 0.9,
    branching: int | None = None,
    reward_low: float = 0.0,
    reward_high: float = 1.0,
    p0: Array | None = None,
) -> FiniteMDP:
    """A random finite MDP.

    Each P(.|s, a) is Dirichlet(1) over `branching` random successor states (all states if None),
    r(s, a) ~ U[reward_low, reward_high], and p0 is uniform unless given.
    """
    if n_states < 1 or n_actions < 1:
        raise ValueError("need at least one state and one action")
    k = n_states if branching is None else int(branching)
    if not 1 <= k <= n_states:
        raise ValueError(f"branching must lie in [1, {n_states}], got {branching}")
    P = np.zeros((n_states, n_actions, n_states))
    for s in range(n_states):
        for a in range(n_actions):
            successors = rng.choice(n_states, size=k, replace=False)
            P[s, a, successors] = rng.dirichlet(np.ones(k))
    r = rng.uniform(reward_low, reward_high, size=(n_states, n_actions))
    p0_arr = np.full(n_states, 1.0 / n_states) if p0 is None else np.asarray(p0, dtype=float)
    return FiniteMDP(P=P, r=r, gamma=gamma, p0=p0_arr)


def chain_mdp(gamma: float = 0.9, goal_reward: float = 1.0, n_actions: int = 2) -> FiniteMDP:
    """The 3-state MDP used for the Appendix B counterexamples.

    State 0 is the start (p0 = e_0). From it, action 0 leads to the absorbing "decoy" state 1
    (reward 0 forever) and every other action to the absorbing "goal" state 2 (reward `goal_reward`
    per step). All actions self-loop in states 1 and 2. The original optimum takes action 1 in state 0
    and has return eta* = gamma * goal_reward / (1 - gamma).
    """
    if n_actions < 2:
        raise ValueError("the chain needs at least two actions")
    P = np.zeros((3, n_actions, 3))
    P[0, 0, 1] = 1.0
    P[0, 1:, 2] = 1.0
    P[1, :, 1] = 1.0
    P[2, :, 2] = 1.0
    r = np.zeros((3, n_actions))
    r[2, :] = goal_reward
    return FiniteMDP(P=P, r=r, gamma=gamma, p0=np.array([1.0, 0.0, 0.0]))


# --------------------------------------------------------------------------------------------------
# Policies, the expert (Assumption 1) and the support indicator
# --------------------------------------------------------------------------------------------------


def one_hot_policy(actions: Sequence[int] | Array, n_actions: int) -> Array:
    """The deterministic policy pi(a|s) = 1[a = actions[s]] as an [S, A] array."""
    actions = np.asarray(actions, dtype=int)
    pi = np.zeros((actions.shape[0], n_actions))
    pi[np.arange(actions.shape[0]), actions] = 1.0
    return pi


def random_policy(n_states: int, n_actions: int, rng: np.random.Generator, concentration: float = 1.0) -> Array:
    """A random stochastic policy, pi(.|s) ~ Dirichlet(concentration) independently per state."""
    return rng.dirichlet(np.full(n_actions, concentration), size=n_states)


def random_deterministic_policy(n_states: int, n_actions: int, rng: np.random.Generator) -> Array:
    """A uniformly random deterministic policy (one-hot rows)."""
    return one_hot_policy(rng.integers(0, n_actions, size=n_states), n_actions)


def soften_policy(base: Array, delta: float) -> Array:
    """Mix a policy with delta-uniform noise: pi_E = delta + (1 - |A| delta) * base.

    Every action then has probability >= delta, i.e. the result satisfies Assumption 1 for any `base`
    (requires 0 <= delta <= 1/|A|; delta = 0 returns `base` itself).
    """
    base = np.asarray(base, dtype=float)
    n_actions = base.shape[-1]
    if not 0.0 <= delta <= 1.0 / n_actions + 1e-15:
        raise ValueError(f"delta must lie in [0, 1/|A|] = [0, {1.0 / n_actions}], got {delta}")
    return delta + (1.0 - n_actions * delta) * base


def random_expert(
    n_states: int,
    n_actions: int,
    rng: np.random.Generator,
    *,
    delta: float,
    base: Array | None = None,
) -> Array:
    """A stochastic expert pi_E satisfying Assumption 1: min_a pi_E(a|s) >= delta > 0 for every s.

    pi_E = soften_policy(base, delta); `base` defaults to a random Dirichlet(1) policy. Pass the greedy
    optimal policy as `base` to get the "optimal expert plus delta-noise" of the Appendix B study.
    """
    if not 0.0 < delta <= 1.0 / n_actions:
        raise ValueError(f"Assumption 1 needs 0 < delta <= 1/|A| = {1.0 / n_actions}, got {delta}")
    if base is None:
        base = random_policy(n_states, n_actions, rng)
    return soften_policy(base, delta)


def policy_transition(mdp: FiniteMDP, pi: Array) -> Array:
    """State-to-state kernel P_pi(s'|s) = sum_a pi(a|s) P(s'|s, a), shape [S, S]."""
    return np.einsum("sa,sat->st", pi, mdp.P)


def occupancy_measure(mdp: FiniteMDP, pi: Array, p0: Array | None = None) -> Array:
    """Eq. 2: rho_pi(s) = sum_t gamma^t Pr(s_t = s | pi), unnormalized (it sums to 1/(1-gamma)).

    Solved exactly: rho_pi = (I - gamma P_pi^T)^{-1} p0. `p0` overrides the MDP's initial distribution.
    """
    start = mdp.p0 if p0 is None else np.asarray(p0, dtype=float)
    P_pi = policy_transition(mdp, pi)
    return np.linalg.solve(np.eye(mdp.n_states) - mdp.gamma * P_pi.T, start)


def support_from_occupancy(mdp: FiniteMDP, pi_E: Array, *, tol: float = 1e-12, p0: Array | None = None) -> Array:
    """supp rho_E: the boolean vector 1[rho_{pi_E}(s) > tol] (Eq. 2 occupancy of the expert).

    `p0` lets the demonstrations start elsewhere than the agent (e.g. demonstrations recorded from
    other initial states). Under Assumption 1 every action has probability >= delta, so this set is
    exactly the set of states reachable from supp p0 under *any* actions.
    """
    return occupancy_measure(mdp, pi_E, p0) > tol


def support_from_mask(mask: Sequence[bool] | Array, n_states: int) -> Array:
    """An arbitrary support indicator given as a mask (e.g. the states present in a finite D_E)."""
    arr = np.asarray(mask)
    if arr.shape != (n_states,):
        raise ValueError(f"support mask must have shape {(n_states,)}, got {arr.shape}")
    return arr.astype(bool)


def support_indicator(
    mdp: FiniteMDP,
    pi_E: Array,
    *,
    mask: Sequence[bool] | Array | None = None,
    tol: float = 1e-12,
    p0: Array | None = None,
) -> Array:
    """1[s in supp rho_E] of Eq. 3: `mask` if given, else computed from the expert's occupancy."""
    if mask is not None:
        return support_from_mask(mask, mdp.n_states)
    return support_from_occupancy(mdp, pi_E, tol=tol, p0=p0)


# --------------------------------------------------------------------------------------------------
# KL, its bound M and the augmented reward
# --------------------------------------------------------------------------------------------------


def kl(pi: Array, pi_E: Array) -> Array:
    """Per-state D_KL(pi(.|s) || pi_E(.|s)) = sum_a pi log(pi / pi_E) (Eq. 25), shape [S].

    Uses 0 log 0 = 0; a state where pi puts mass on an action with pi_E = 0 gets +inf.
    """
    pi = np.asarray(pi, dtype=float)
    pi_E = np.asarray(pi_E, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(pi > 0.0, pi * (np.log(pi) - np.log(pi_E)), 0.0)
    return terms.sum(axis=-1)


def kl_bound_M(n_actions: int, delta: float) -> float:
    """Appendix C.1: M = log|A| + log(1/delta) bounds D_KL(pi, pi_E) for every pi under Assumption 1.

    (The bound is loose by log|A|: -sum_a pi log pi_E <= log(1/delta) and -H(pi) <= 0, so in fact
    KL <= log(1/min_a pi_E) <= log(1/delta).)
    """
    if not 0.0 < delta <= 1.0 / n_actions:
        raise ValueError(f"Assumption 1 needs 0 < delta <= 1/|A| = {1.0 / n_actions}, got {delta}")
    return float(np.log(n_actions) + np.log(1.0 / delta))


def kl_reward(pi: Array, pi_E: Array, support: Array, M: float) -> Array:
    """Eq. 3: the policy-dependent KL augmented reward 1[s in supp rho_E] (M - D_KL(pi(.|s), pi_E(.|s))).

    Shape [S] (it does not depend on the action). It lies in [0, M] whenever KL <= M (Appendix C.1).
    """
    return np.where(support, M - kl(pi, pi_E), 0.0)


def augmented_reward(mdp: FiniteMDP, pi: Array, pi_E: Array, support: Array, M: float) -> Array:
    """Eq. 26: the reshaped reward r_bar_pi(s, a) = r(s, a) + 1[s in supp] (M - KL), shape [S, A]."""
    return mdp.r + kl_reward(pi, pi_E, support, M)[:, None]


# --------------------------------------------------------------------------------------------------
# Demonstration policy evaluation (Eq. 6-7, Lemma 1, Eq. 20-21)
# --------------------------------------------------------------------------------------------------


def demonstration_value_from_q(q: Array, pi: Array, pi_E: Array, support: Array, M: float) -> Array:
    """Eq. 7 (= Eq. 20 at the fixed point): V(s) = E_{a~pi}[Q(s, a)] + 1[s in supp] (M - KL(pi, pi_E))."""
    return np.sum(pi * q, axis=1) + kl_reward(pi, pi_E, support, M)


def demonstration_bellman_backup(mdp: FiniteMDP, q: Array, pi: Array, pi_E: Array, support: Array, M: float) -> Array:
    """Eq. 6: T^pi Q(s, a) = r(s, a) + gamma E_{s'~P(.|s,a)}[V(s')], with V from Eq. 7."""
    v = demonstration_value_from_q(q, pi, pi_E, support, M)  # Eq. 7
    return mdp.r + mdp.gamma * mdp.P @ v  # Eq. 6


def policy_evaluation_iterates(
    mdp: FiniteMDP, pi: Array, pi_E: Array, support: Array, M: float, q0: Array, n_iter: int
) -> list[Array]:
    """Lemma 1: the sequence Q^0, Q^1 = T^pi Q^0, ..., Q^n_iter (Eq. 6-7 applied n_iter times)."""
    iterates = [np.asarray(q0, dtype=float)]
    for _ in range(n_iter):
        iterates.append(demonstration_bellman_backup(mdp, iterates[-1], pi, pi_E, support, M))
    return iterates


def evaluate_policy_iterative(
    mdp: FiniteMDP,
    pi: Array,
    pi_E: Array,
    support: Array,
    M: float,
    q0: Array | None = None,
    *,
    tol: float = 1e-12,
    max_iter: int = 100_000,
) -> Array:
    """Lemma 1: iterate Q^{k+1} = T^pi Q^k (Eq. 6) until ||Q^{k+1} - Q^k||_inf <= tol.

    T^pi is a gamma-contraction in the sup norm (Eq. 27: standard evaluation with reward r_bar_pi),
    so the result is within gamma tol / (1 - gamma) of Q^pi.
    """
    q = np.zeros_like(mdp.r) if q0 is None else np.asarray(q0, dtype=float)
    for _ in range(max_iter):
        q_next = demonstration_bellman_backup(mdp, q, pi, pi_E, support, M)
        if np.max(np.abs(q_next - q)) <= tol:
            return q_next
        q = q_next
    raise RuntimeError(f"policy evaluation did not reach tol={tol} in {max_iter} iterations")


def evaluate_policy_exact(mdp: FiniteMDP, pi: Array, pi_E: Array, support: Array, M: float) -> tuple[Array, Array]:
    """Exact demonstration Q^pi and V^pi (Eq. 18-21) by one linear solve.

    Substituting Eq. 21 into Eq. 20 gives V = r_pi + b_pi + gamma P_pi V, where r_pi(s) = E_pi[r(s, .)] and
    b_pi(s) = 1[s in supp] (M - KL(pi(.|s), pi_E(.|s))); hence V^pi = (I - gamma P_pi)^{-1} (r_pi + b_pi)
    (Eq. 20) and Q^pi = r + gamma P V^pi (Eq. 21).
    """
    bonus = kl_reward(pi, pi_E, support, M)
    if not np.all(np.isfinite(bonus)):
        raise ValueError("KL(pi || pi_E) is infinite on the support: pi puts mass where pi_E is zero")
    r_pi = np.sum(pi * mdp.r, axis=1)
    P_pi = policy_transition(mdp, pi)
    v = np.linalg.solve(np.eye(mdp.n_states) - mdp.gamma * P_pi, r_pi + bonus)  # Eq. 20
    q = mdp.r + mdp.gamma * mdp.P @ v  # Eq. 21
    return q, v


# --------------------------------------------------------------------------------------------------
# Demonstration policy improvement (Eq. 8, Lemma 2) and iteration (Theorem 1)
# --------------------------------------------------------------------------------------------------


def improvement_objective(q: Array, pi_new: Array, pi_E: Array, support: Array) -> Array:
    """Eq. 8 / Eq. 28: F(pi'(.|s)) = E_{a~pi'}[Q(s, a)] - 1[s in supp] D_KL(pi'(.|s), pi_E(.|s)), [S]."""
    return np.sum(pi_new * q, axis=1) - np.where(support, kl(pi_new, pi_E), 0.0)


def _weighted_logsumexp(q: Array, weights: Array) -> Array:
    """log sum_a w(a) exp(q(a)) per row, stable, with w = 0 allowed (those actions are dropped)."""
    with np.errstate(divide="ignore"):
        logits = q + np.log(weights)
    m = np.max(logits, axis=1, keepdims=True)
    return (m + np.log(np.sum(np.exp(logits - m), axis=1, keepdims=True)))[:, 0]


def improve_policy(q: Array, pi_E: Array, support: Array) -> Array:
    """Eq. 8 in closed form: pi'(.|s) = argmax_{pi'} E_{pi'}[Q(s, .)] - 1[s in supp] KL(pi' || pi_E)(s).

    On the support (derivation in docs/dpi.md): for any distribution p over actions,

        E_p[Q] - KL(p || pi_E) = sum_a p(a) (Q(a) + log pi_E(a) - log p(a))
                               = log Z - KL(p || q*),   q*(a) = pi_E(a) exp(Q(a)) / Z,
                                                        Z = sum_a pi_E(a) exp(Q(a)),

    and KL(p || q*) >= 0 with equality iff p = q* (Gibbs' inequality). So the unique maximizer is
    pi'(a|s) = pi_E(a|s) exp(Q(s, a)) / Z(s) = softmax_a(Q(s, a) + log pi_E(a|s)), with maximal value
    log sum_a pi_E(a|s) exp(Q(s, a)).

    Off the support the objective E_p[Q] is linear in p, maximized by any p on argmax_a Q(s, a); we take
    the deterministic one-hot policy on the argmax (ties broken by the lowest action index). Such
    policies are in Pi (all policies); on the support pi' always keeps full support because pi_E >= delta,
    so KL(pi' || pi_E) <= log(1/delta) <= M there.
    """
    q = np.asarray(q, dtype=float)
    with np.errstate(divide="ignore"):
        logits = q + np.log(pi_E)
    logits = logits - np.max(logits, axis=1, keepdims=True)
    soft = np.exp(logits)
    soft /= soft.sum(axis=1, keepdims=True)
    greedy = one_hot_policy(np.argmax(q, axis=1), q.shape[1])
    return np.where(np.asarray(support, dtype=bool)[:, None], soft, greedy)


@dataclass
class DPIResult:
    """The run of `demonstration_policy_iteration`: policies[i] and q_functions[i] = Q^{policies[i]}."""

    policies: list[Array]
    q_functions: list[Array]
    converged: bool
    """True when ||pi_{i+1} - pi_i||_inf <= tol was reached within max_iter improvements."""

    @property
    def policy(self) -> Array:
        """The last (converged) policy pi*."""
        return self.policies[-1]

    @property
    def q(self) -> Array:
        """Q^{pi*} of the last policy."""
        return self.q_functions[-1]

    @property
    def iterations(self) -> int:
        """Number of improvement steps taken."""
        return len(self.policies) - 1


def demonstration_policy_iteration(
    mdp: FiniteMDP,
    pi_E: Array,
    support: Array,
    M: float,
    *,
    pi_init: Array | None = None,
    tol: float = 1e-10,
    max_iter: int = 200,
) -> DPIResult:
    """Theorem 1: alternate exact evaluation (Eq. 20-21) and the Eq. 8 improvement from pi_init.

    Stops when the policy stops changing: max_{s,a} |pi_{i+1}(a|s) - pi_i(a|s)| <= tol. pi_init defaults
    to the uniform policy (it must have finite KL to pi_E on the support).
    """
    pi = np.full_like(mdp.r, 1.0 / mdp.n_actions) if pi_init is None else np.asarray(pi_init, dtype=float)
    q, _ = evaluate_policy_exact(mdp, pi, pi_E, support, M)
    policies, q_functions = [pi], [q]
    for _ in range(max_iter):
        pi_next = improve_policy(q, pi_E, support)  # Eq. 8
        q, _ = evaluate_policy_exact(mdp, pi_next, pi_E, support, M)  # Eq. 20-21
        change = float(np.max(np.abs(pi_next - pi)))
        policies.append(pi_next)
        q_functions.append(q)
        pi = pi_next
        if change <= tol:
            return DPIResult(policies, q_functions, converged=True)
    return DPIResult(policies, q_functions, converged=False)


def demonstration_optimal_backup(mdp: FiniteMDP, q: Array, pi_E: Array, support: Array, M: float) -> Array:
    """The demonstration optimal Bellman operator (Eq. 6 with the Eq. 8 maximum inside Eq. 7):

        Q(s, a) <- r(s, a) + gamma E_{s'}[max_{pi'} E_{pi'}[Q(s', .)] + 1[s' in supp] (M - KL(pi' || pi_E))],

    where the inner maximum is max_a Q(s', a) off the support and M + log sum_a pi_E(a|s') exp(Q(s', a))
    on it (the closed form of `improve_policy`). It is a gamma-contraction (the weighted log-sum-exp is
    1-Lipschitz in the sup norm), so its fixed point is unique.
    """
    v_star = np.where(support, M + _weighted_logsumexp(q, pi_E), np.max(q, axis=1))
    return mdp.r + mdp.gamma * mdp.P @ v_star


def demonstration_value_iteration(
    mdp: FiniteMDP,
    pi_E: Array,
    support: Array,
    M: float,
    *,
    tol: float = 1e-12,
    max_iter: int = 100_000,
) -> Array:
    """Value iteration on `demonstration_optimal_backup` from Q = 0 until the sup change is <= tol."""
    q = np.zeros_like(mdp.r)
    for _ in range(max_iter):
        q_next = demonstration_optimal_backup(mdp, q, pi_E, support, M)
        if np.max(np.abs(q_next - q)) <= tol:
            return q_next
        q = q_next
    raise RuntimeError(f"demonstration value iteration did not reach tol={tol} in {max_iter} iterations")


# --------------------------------------------------------------------------------------------------
# Objectives: J of Eq. 16/17 and the original return eta of Eq. 1
# --------------------------------------------------------------------------------------------------


def objective_J(mdp: FiniteMDP, pi: Array, pi_E: Array, support: Array, M: float) -> float:
    """Eq. 16: J(pi) = E_{(s,a)~rho_pi}[r(s, a) + 1[s in supp] (M - KL(pi(.|s), pi_E(.|s)))].

    Computed exactly with the (unnormalized) occupancy measure of Eq. 2 from p0; it equals Eq. 17
    (the discounted sum along trajectories), i.e. E_{s~p0}[V^pi(s)] of Eq. 18.
    """
    rho = occupancy_measure(mdp, pi)
    per_state = np.sum(pi * mdp.r, axis=1) + kl_reward(pi, pi_E, support, M)
    return float(rho @ per_state)


def original_return(mdp: FiniteMDP, pi: Array) -> float:
    """Eq. 1: eta(pi) = E[sum_t gamma^t r(s_t, a_t)] = sum_{s,a} rho_pi(s) pi(a|s) r(s, a), from p0."""
    rho = occupancy_measure(mdp, pi)
    return float(rho @ np.sum(pi * mdp.r, axis=1))


def optimal_policy_original(mdp: FiniteMDP, max_iter: int = 10_000) -> tuple[Array, Array]:
    """The optimal deterministic policy pi* of the original objective (Eq. 1) and its Q*, by exact
    (Howard) policy iteration; the current action is kept on ties so the loop terminates."""
    actions = np.zeros(mdp.n_states, dtype=int)
    idx = np.arange(mdp.n_states)
    for _ in range(max_iter):
        pi = one_hot_policy(actions, mdp.n_actions)
        v = np.linalg.solve(np.eye(mdp.n_states) - mdp.gamma * policy_transition(mdp, pi), mdp.r[idx, actions])
        q = mdp.r + mdp.gamma * mdp.P @ v
        best = np.argmax(q, axis=1)
        keep = q[idx, actions] >= q[idx, best] - 1e-12
        new_actions = np.where(keep, actions, best)
        if np.array_equal(new_actions, actions):
            return pi, q
        actions = new_actions
    raise RuntimeError("policy iteration did not terminate")


# --------------------------------------------------------------------------------------------------
# Appendix B: the optimal-policy invariance claim, measured
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class InvarianceRow:
    """One measurement of Appendix B's claim "argmax J = argmax eta"."""

    delta: float
    """min_a pi_E(a|s) of the expert (0 = deterministic expert, outside Assumption 1)."""
    M: float
    """The M used in the augmented reward."""
    eta_star: float
    """Original optimum eta(pi*) = E_{p0}[V_r^{pi*}] (Eq. 1)."""
    eta_dpi: float
    """Original return eta(pi_DPI) of the DPI-optimal policy."""
    eta_expert: float
    """Original return eta(pi_E) of the expert itself."""
    j_star: float
    """J(pi*) (Eq. 16) of the original optimum."""
    j_dpi: float
    """J(pi_DPI) (Eq. 16) of the DPI-optimal policy."""
    tv_support: float
    """max over support states of the total-variation distance between pi_DPI(.|s) and pi*(.|s)
    (uninformative at states where all actions are equally good: pi* then picks the lowest index)."""
    iterations: int
    """DPI improvement steps until convergence."""

    @property
    def eta_gap(self) -> float:
        """eta(pi*) - eta(pi_DPI) >= 0: the loss in original return; 0 iff the invariance holds."""
        return self.eta_star - self.eta_dpi

    @property
    def j_gap(self) -> float:
        """J(pi_DPI) - J(pi*) >= 0: how much pi* falls short of being J-optimal (first half of App. B)."""
        return self.j_dpi - self.j_star


def invariance_row(
    mdp: FiniteMDP, pi_E: Array, support: Array, M: float, delta: float, *, pi_init: Array | None = None
) -> InvarianceRow:
    """Run DPI for (pi_E, support, M) and compare its optimum with the original optimum pi*."""
    pi_star, _ = optimal_policy_original(mdp)
    result = demonstration_policy_iteration(mdp, pi_E, support, M, pi_init=pi_init)
    if not result.converged:
        raise RuntimeError("DPI did not converge")
    pi_dpi = result.policy
    tv = 0.5 * np.abs(pi_dpi - pi_star).sum(axis=1)
    return InvarianceRow(
        delta=delta,
        M=M,
        eta_star=original_return(mdp, pi_star),
        eta_dpi=original_return(mdp, pi_dpi),
        eta_expert=original_return(mdp, pi_E),
        j_star=objective_J(mdp, pi_star, pi_E, support, M),
        j_dpi=objective_J(mdp, pi_dpi, pi_E, support, M),
        tv_support=float(tv[support].max()) if np.any(support) else 0.0,
        iterations=result.iterations,
    )


def appendix_b_soft_optimal_expert(mdp: FiniteMDP, deltas: Sequence[float]) -> list[InvarianceRow]:
    """Case (a)/(b): pi_E = soften_policy(pi*, delta), support from the expert's occupancy.

    delta > 0 satisfies Assumption 1 with M = kl_bound_M(|A|, delta). delta = 0 is the paper's literal
    assumption pi_E = pi* (deterministic, outside Assumption 1: M = log(1/0) = inf); there Eq. 8 returns
    pi_E itself on the support for any Q, DPI is started from pi_E, and M = 0 is used (with full
    support M only shifts every Q^pi by the same constant gamma M / (1 - gamma), so the policies do not
    depend on it).
    """
    pi_star, _ = optimal_policy_original(mdp)
    rows = []
    for delta in deltas:
        pi_E = soften_policy(pi_star, delta)
        support = support_from_occupancy(mdp, pi_E)
        if delta > 0:
            rows.append(invariance_row(mdp, pi_E, support, kl_bound_M(mdp.n_actions, delta), delta))
        else:
            rows.append(invariance_row(mdp, pi_E, support, 0.0, 0.0, pi_init=pi_E))
    return rows


def appendix_b_suboptimal_expert(mdp: FiniteMDP, base: Array, deltas: Sequence[float]) -> list[InvarianceRow]:
    """Counterexample (c2): pi_E = soften_policy(base, delta) for a suboptimal deterministic `base`,
    support from the expert's occupancy (delta = 0 handled as in `appendix_b_soft_optimal_expert`)."""
    rows = []
    for delta in deltas:
        pi_E = soften_policy(base, delta)
        support = support_from_occupancy(mdp, pi_E)
        if delta > 0:
            rows.append(invariance_row(mdp, pi_E, support, kl_bound_M(mdp.n_actions, delta), delta))
        else:
            rows.append(invariance_row(mdp, pi_E, support, 0.0, 0.0, pi_init=pi_E))
    return rows


def appendix_b_restricted_support(mdp: FiniteMDP, demo_p0: Array, deltas: Sequence[float]) -> list[InvarianceRow]:
    """Counterexample (c1): an optimal-plus-noise expert pi_E = soften_policy(pi*, delta) whose
    demonstrations start from `demo_p0`, so supp rho_E (Eq. 2 from demo_p0) misses part of the agent's
    reachable states."""
    pi_star, _ = optimal_policy_original(mdp)
    rows = []
    for delta in deltas:
        pi_E = soften_policy(pi_star, delta)
        support = support_from_occupancy(mdp, pi_E, p0=demo_p0)
        rows.append(invariance_row(mdp, pi_E, support, kl_bound_M(mdp.n_actions, delta), delta))
    return rows


DELTAS: tuple[float, ...] = (0.25, 0.1, 1e-2, 1e-3, 1e-4, 1e-6, 0.0)
"""The expert noise levels of the Appendix B table (0.25 = 1/|A| is the uniform expert for |A| = 4)."""


def _format_rows(title: str, rows: Sequence[InvarianceRow]) -> str:
    header = (
        f"{'delta':>8} {'M':>7} {'eta(pi*)':>10} {'eta(pi_E)':>10} {'eta(DPI)':>10} {'eta gap':>10} "
        f"{'J(DPI)-J(pi*)':>14} {'TV on supp':>11} {'iters':>5}"
    )
    lines = [title, header]
    for row in rows:
        lines.append(
            f"{row.delta:>8.2g} {row.M:>7.3f} {row.eta_star:>10.5f} {row.eta_expert:>10.5f} "
            f"{row.eta_dpi:>10.5f} {row.eta_gap:>10.3e} {row.j_gap:>14.3e} {row.tv_support:>11.3e} "
            f"{row.iterations:>5d}"
        )
    return "\n".join(lines)


def main() -> None:
    """Print the Appendix B gap table (the numbers quoted in docs/dpi.md)."""
    rng = np.random.default_rng(0)
    mdp = random_mdp(12, 4, rng, gamma=0.9)
    print(
        _format_rows(
            "(a)/(b) random MDP S=12 A=4 gamma=0.9 seed=0, pi_E = delta-soft pi*, "
            "support = supp rho_E (all states)"
            "\n        delta=0: pi_E = pi* exactly (outside Assumption 1), M=0 nominal",
            appendix_b_soft_optimal_expert(mdp, DELTAS),
        )
    )
    print()
    print("(a) eta gap / delta at delta = 1e-6 on the test grid (gamma=0.9, p0 uniform, full support):")
    for n_states, n_actions in ((3, 2), (6, 3), (12, 4)):
        ratios = []
        for seed in (0, 1, 2):
            grid_mdp = random_mdp(n_states, n_actions, np.random.default_rng(seed), gamma=0.9)
            (row,) = appendix_b_soft_optimal_expert(grid_mdp, [1e-6])
            ratios.append(row.eta_gap / row.delta)
        print(f"    S={n_states:<2d} A={n_actions}: " + "  ".join(f"seed {i}: {x:7.3f}" for i, x in enumerate(ratios)))
    pi_star, _ = optimal_policy_original(mdp)
    bad = one_hot_policy((np.argmax(pi_star, axis=1) + 1) % mdp.n_actions, mdp.n_actions)
    print()
    print(
        _format_rows(
            "(c2) same MDP, pi_E = delta-soft of a suboptimal deterministic policy (a*+1 mod |A|), "
            "support = supp rho_E",
            appendix_b_suboptimal_expert(mdp, bad, DELTAS),
        )
    )
    chain_deltas = DELTAS[:-1]
    for goal in (1.0, 3.0):
        chain = chain_mdp(gamma=0.9, goal_reward=goal)
        print()
        print(
            _format_rows(
                f"(c1) chain MDP goal_reward={goal:g}, pi_E = delta-soft pi*, demonstrations start in "
                "the decoy state 1 -> supp rho_E = {1}",
                appendix_b_restricted_support(chain, np.array([0.0, 1.0, 0.0]), chain_deltas),
            )
        )
    chain = chain_mdp(gamma=0.9, goal_reward=1.0)
    bad_chain = one_hot_policy([0, 0, 0], 2)
    print()
    print(
        _format_rows(
            "(c2) chain MDP goal_reward=1, pi_E = delta-soft 'always action 0' (to the decoy), "
            "support = supp rho_E (all states if delta > 0)",
            appendix_b_suboptimal_expert(chain, bad_chain, (0.5, *chain_deltas[1:], 0.0)),
        )
    )


if __name__ == "__main__":
    main()
