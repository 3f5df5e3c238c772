"""Numerical checks of Demonstration Policy Iteration (Section 4.1, Appendix A-C) on random finite MDPs.

Every test compares two independent computations or checks an inequality that a wrong implementation
would break. The Appendix B tests assert what we measured, not what the paper claims (see docs/dpi.md).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dac_ros.theory import dpi
from dac_ros.theory.dpi import (
    FiniteMDP,
    chain_mdp,
    demonstration_policy_iteration,
    demonstration_value_iteration,
    evaluate_policy_exact,
    improve_policy,
    improvement_objective,
    kl,
    kl_bound_M,
    kl_reward,
    objective_J,
    one_hot_policy,
    optimal_policy_original,
    original_return,
    random_deterministic_policy,
    random_expert,
    random_mdp,
    random_policy,
    soften_policy,
    support_from_occupancy,
    support_indicator,
)

SIZES = [(3, 2), (6, 3), (12, 4)]
SEEDS = [0, 1, 2]
DELTA = 0.05


def _setup(n_states: int, n_actions: int, seed: int, support_mode: str):
    """A random MDP, an Assumption-1 expert, its support (full from occupancy, or a random mask) and M."""
    rng = np.random.default_rng(1000 * seed + 10 * n_states + n_actions)
    mdp = random_mdp(n_states, n_actions, rng, gamma=0.9)
    delta = min(DELTA, 1.0 / n_actions)
    pi_E = random_expert(n_states, n_actions, rng, delta=delta)
    if support_mode == "occupancy":
        support = support_indicator(mdp, pi_E)
    else:
        mask = rng.random(n_states) < 0.5
        mask[0] = True
        mask[-1] = False  # at least one state on and one off the support
        support = support_indicator(mdp, pi_E, mask=mask)
    return mdp, pi_E, support, kl_bound_M(n_actions, delta), rng


params = pytest.mark.parametrize(
    ("n_states", "n_actions", "seed", "support_mode"),
    [(s, a, seed, mode) for (s, a) in SIZES for seed in SEEDS for mode in ("occupancy", "mask")],
)


# ------------------------------------------------------------------------------------------------
# Building blocks
# ------------------------------------------------------------------------------------------------


def test_finite_mdp_validates_its_arrays():
    rng = np.random.default_rng(0)
    mdp = random_mdp(4, 2, rng)
    with pytest.raises(ValueError):
        FiniteMDP(P=mdp.P * 2.0, r=mdp.r, gamma=0.9, p0=mdp.p0)
    with pytest.raises(ValueError):
        FiniteMDP(P=mdp.P, r=mdp.r[:, :1], gamma=0.9, p0=mdp.p0)
    with pytest.raises(ValueError):
        FiniteMDP(P=mdp.P, r=mdp.r, gamma=1.0, p0=mdp.p0)
    with pytest.raises(ValueError):
        FiniteMDP(P=mdp.P, r=mdp.r, gamma=0.9, p0=np.ones(4))


@pytest.mark.parametrize(("n_states", "n_actions"), SIZES)
@pytest.mark.parametrize("delta", [1e-3, 0.05, "uniform"])
def test_random_expert_satisfies_assumption_1(n_states, n_actions, delta):
    rng = np.random.default_rng(7)
    delta = 1.0 / n_actions if delta == "uniform" else delta
    pi_E = random_expert(n_states, n_actions, rng, delta=delta)
    assert pi_E.shape == (n_states, n_actions)
    np.testing.assert_allclose(pi_E.sum(axis=1), 1.0, atol=1e-12)
    assert pi_E.min() >= delta * (1.0 - 1e-12)
    with pytest.raises(ValueError):
        random_expert(n_states, n_actions, rng, delta=0.0)
    with pytest.raises(ValueError):
        random_expert(n_states, n_actions, rng, delta=1.0 / n_actions + 1e-3)


def test_kl_matches_definition_and_conventions():
    rng = np.random.default_rng(3)
    pi = rng.dirichlet(np.ones(4), size=5)
    pi_E = rng.dirichlet(np.ones(4), size=5)
    expected = [sum(p * math.log(p / q) for p, q in zip(pi[s], pi_E[s], strict=True)) for s in range(5)]
    np.testing.assert_allclose(kl(pi, pi_E), expected, rtol=1e-12)
    np.testing.assert_allclose(kl(pi_E, pi_E), 0.0, atol=1e-15)
    # 0 log 0 = 0, and mass where pi_E = 0 costs +inf
    assert kl(np.array([[1.0, 0.0]]), np.array([[0.5, 0.5]]))[0] == pytest.approx(math.log(2.0))
    assert np.isinf(kl(np.array([[0.5, 0.5]]), np.array([[1.0, 0.0]]))[0])
    assert kl_bound_M(4, 0.01) == pytest.approx(math.log(4) + math.log(100))


@params
def test_kl_and_augmented_reward_bounds(n_states, n_actions, seed, support_mode):
    mdp, pi_E, support, M, rng = _setup(n_states, n_actions, seed, support_mode)
    delta = min(DELTA, 1.0 / n_actions)
    policies = [random_policy(n_states, n_actions, rng, c) for c in (0.1, 1.0, 10.0)]
    policies += [random_deterministic_policy(n_states, n_actions, rng) for _ in range(10)]
    policies += [pi_E, np.full((n_states, n_actions), 1.0 / n_actions)]
    for pi in policies:
        d = kl(pi, pi_E)
        assert np.all(d >= -1e-12)
        assert np.all(d <= math.log(1.0 / delta) + 1e-12)  # the tight bound
        assert np.all(d <= M)  # Appendix C.1
        bonus = kl_reward(pi, pi_E, support, M)
        assert np.all(bonus >= -1e-12) and np.all(bonus <= M + 1e-12)
        assert np.all(bonus[~support] == 0.0)
        shaped = dpi.augmented_reward(mdp, pi, pi_E, support, M) - mdp.r
        assert np.all(shaped >= -1e-12) and np.all(shaped <= M + 1e-12)
    # the worst deterministic policy (one-hot on argmin pi_E) attains KL = log(1 / min_a pi_E(a|s))
    worst = one_hot_policy(np.argmin(pi_E, axis=1), n_actions)
    np.testing.assert_allclose(kl(worst, pi_E), -np.log(pi_E.min(axis=1)), rtol=1e-12)


# ------------------------------------------------------------------------------------------------
# Lemma 1: demonstration policy evaluation
# ------------------------------------------------------------------------------------------------


@params
def test_lemma1_iterated_backup_converges_geometrically_to_exact_q(n_states, n_actions, seed, support_mode):
    mdp, pi_E, support, M, rng = _setup(n_states, n_actions, seed, support_mode)
    pi = random_policy(n_states, n_actions, rng)
    q_exact, v_exact = evaluate_policy_exact(mdp, pi, pi_E, support, M)
    # the linear solve satisfies Eq. 20 and Eq. 21
    np.testing.assert_allclose(v_exact, np.sum(pi * q_exact, 1) + kl_reward(pi, pi_E, support, M), atol=1e-10)
    np.testing.assert_allclose(q_exact, mdp.r + mdp.gamma * mdp.P @ v_exact, atol=1e-10)

    q0 = rng.normal(scale=50.0, size=(n_states, n_actions))
    iterates = dpi.policy_evaluation_iterates(mdp, pi, pi_E, support, M, q0, n_iter=300)
    errors = np.array([np.max(np.abs(q - q_exact)) for q in iterates])
    assert errors[0] > 1.0
    # contraction: ||Q^{k+1} - Q^pi|| <= gamma ||Q^k - Q^pi|| (up to round-off of the exact solve)
    assert np.all(errors[1:] <= mdp.gamma * errors[:-1] + 1e-11)
    assert np.all(errors <= mdp.gamma ** np.arange(len(errors)) * errors[0] + 1e-11)
    assert errors[-1] < 1e-8
    q_iter = dpi.evaluate_policy_iterative(mdp, pi, pi_E, support, M, q0)
    np.testing.assert_allclose(q_iter, q_exact, atol=1e-9)


# ------------------------------------------------------------------------------------------------
# Eq. 8 in closed form, and Lemma 2
# ------------------------------------------------------------------------------------------------


@params
def test_eq8_closed_form_is_the_argmax(n_states, n_actions, seed, support_mode):
    _, pi_E, support, _, rng = _setup(n_states, n_actions, seed, support_mode)
    q = rng.normal(scale=3.0, size=(n_states, n_actions))
    pi_new = improve_policy(q, pi_E, support)
    np.testing.assert_allclose(pi_new.sum(axis=1), 1.0, atol=1e-12)
    # on the support: pi' ∝ pi_E exp(Q); off it: one-hot on argmax Q
    expected_soft = pi_E * np.exp(q)
    expected_soft /= expected_soft.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(pi_new[support], expected_soft[support], rtol=1e-12)
    np.testing.assert_array_equal(pi_new[~support], one_hot_policy(np.argmax(q, 1), n_actions)[~support])
    # the maximum value: log sum_a pi_E exp(Q) on the support, max_a Q off it
    f_best = improvement_objective(q, pi_new, pi_E, support)
    np.testing.assert_allclose(f_best[support], np.log(np.sum(pi_E * np.exp(q), 1))[support], rtol=1e-12)
    np.testing.assert_allclose(f_best[~support], q.max(axis=1)[~support], rtol=1e-12)
    # no other policy does better: random stochastic candidates and every deterministic one
    candidates = [random_policy(n_states, n_actions, rng, c) for c in (0.05, 0.3, 1.0, 5.0) for _ in range(50)]
    candidates += [one_hot_policy(np.full(n_states, a), n_actions) for a in range(n_actions)]
    candidates += [pi_E]
    for cand in candidates:
        assert np.all(improvement_objective(q, cand, pi_E, support) <= f_best + 1e-12)


def test_eq8_greedy_ties_break_to_lowest_index_and_deterministic_expert_is_copied():
    q = np.array([[1.0, 3.0, 3.0], [2.0, 2.0, 2.0]])
    pi_E = np.full((2, 3), 1.0 / 3.0)
    pi_new = improve_policy(q, pi_E, np.array([False, False]))
    np.testing.assert_array_equal(pi_new, [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    # with a deterministic pi_E (delta = 0, outside Assumption 1) Eq. 8 returns pi_E whatever Q is
    pi_det = one_hot_policy([2, 0], 3)
    np.testing.assert_array_equal(improve_policy(100.0 * q, pi_det, np.array([True, True])), pi_det)


@params
def test_lemma2_improvement_is_monotone(n_states, n_actions, seed, support_mode):
    mdp, pi_E, support, M, rng = _setup(n_states, n_actions, seed, support_mode)
    for concentration in (0.2, 1.0, 5.0):
        pi_old = random_policy(n_states, n_actions, rng, concentration)
        q_old, _ = evaluate_policy_exact(mdp, pi_old, pi_E, support, M)
        pi_new = improve_policy(q_old, pi_E, support)
        q_new, _ = evaluate_policy_exact(mdp, pi_new, pi_E, support, M)
        assert np.all(q_new >= q_old - 1e-9)
        assert np.max(q_new - q_old) > 1e-6  # a random policy is not already optimal


# ------------------------------------------------------------------------------------------------
# Theorem 1: demonstration policy iteration
# ------------------------------------------------------------------------------------------------


@params
def test_theorem1_dpi_converges_to_the_dominating_fixed_point(n_states, n_actions, seed, support_mode):
    mdp, pi_E, support, M, rng = _setup(n_states, n_actions, seed, support_mode)
    result = demonstration_policy_iteration(mdp, pi_E, support, M, tol=1e-12)
    assert result.converged
    assert result.iterations <= 15  # finitely many (and few: the soft part converges quadratically)
    for q_prev, q_next in zip(result.q_functions, result.q_functions[1:], strict=False):
        assert np.all(q_next >= q_prev - 1e-9)  # Lemma 2 along the run
    pi_star, q_star = result.policy, result.q
    # off the support the converged policy is deterministic, on it it keeps full support
    assert np.all(np.isin(pi_star[~support], (0.0, 1.0)))
    assert np.all(pi_star[support] > 0.0)
    # fixed point: pi* is its own Eq. 8 improvement
    np.testing.assert_allclose(improve_policy(q_star, pi_E, support), pi_star, atol=1e-10)
    # Q* is the fixed point of the demonstration optimal Bellman operator, found independently
    q_vi = demonstration_value_iteration(mdp, pi_E, support, M)
    np.testing.assert_allclose(q_star, q_vi, atol=1e-8)
    # domination: Q* >= Q^pi and J(pi*) >= J(pi) for many pi
    others = [random_policy(n_states, n_actions, rng, c) for c in (0.1, 1.0, 10.0) for _ in range(10)]
    others += [random_deterministic_policy(n_states, n_actions, rng) for _ in range(20)]
    others += [pi_E, np.full((n_states, n_actions), 1.0 / n_actions)]
    j_star = objective_J(mdp, pi_star, pi_E, support, M)
    for pi in others:
        q_pi, _ = evaluate_policy_exact(mdp, pi, pi_E, support, M)
        assert np.all(q_star >= q_pi - 1e-9)
        assert j_star >= objective_J(mdp, pi, pi_E, support, M) - 1e-9
    # any starting policy reaches the same Q*
    for pi_init in (
        random_deterministic_policy(n_states, n_actions, rng),
        random_policy(n_states, n_actions, rng),
    ):
        other = demonstration_policy_iteration(mdp, pi_E, support, M, pi_init=pi_init, tol=1e-12)
        assert other.converged
        np.testing.assert_allclose(other.q, q_star, atol=1e-8)


# ------------------------------------------------------------------------------------------------
# Objective J (Eq. 16/17) and the support
# ------------------------------------------------------------------------------------------------


@params
def test_objective_J_occupancy_form_equals_trajectory_form(n_states, n_actions, seed, support_mode):
    mdp, pi_E, support, M, rng = _setup(n_states, n_actions, seed, support_mode)
    pi = random_policy(n_states, n_actions, rng)
    rho = dpi.occupancy_measure(mdp, pi)
    assert rho.sum() == pytest.approx(1.0 / (1.0 - mdp.gamma))
    j_occupancy = objective_J(mdp, pi, pi_E, support, M)  # Eq. 16
    _, v = evaluate_policy_exact(mdp, pi, pi_E, support, M)
    assert j_occupancy == pytest.approx(float(mdp.p0 @ v), rel=1e-10)  # Eq. 17-18 via V^pi
    # Eq. 17 as a (truncated) discounted sum over time of the state distribution
    per_state = np.sum(pi * mdp.r, 1) + kl_reward(pi, pi_E, support, M)
    P_pi, dist, total = dpi.policy_transition(mdp, pi), mdp.p0.copy(), 0.0
    for t in range(400):
        total += mdp.gamma**t * dist @ per_state
        dist = dist @ P_pi
    assert j_occupancy == pytest.approx(total, rel=1e-10)
    # with an empty support the augmented reward vanishes and J reduces to eta (Eq. 1)
    assert objective_J(mdp, pi, pi_E, np.zeros(n_states, bool), M) == pytest.approx(original_return(mdp, pi))


@pytest.mark.parametrize("seed", SEEDS)
def test_support_from_occupancy_is_the_reachable_set(seed):
    rng = np.random.default_rng(seed)
    p0 = np.zeros(12)
    p0[0] = 1.0
    mdp = random_mdp(12, 2, rng, branching=1, p0=p0)
    pi_E = random_expert(12, 2, rng, delta=0.1)
    support = support_from_occupancy(mdp, pi_E)
    reachable, frontier = {0}, [0]
    while frontier:
        s = frontier.pop()
        for s_next in np.flatnonzero(mdp.P[s].sum(axis=0) > 0):
            if int(s_next) not in reachable:
                reachable.add(int(s_next))
                frontier.append(int(s_next))
    np.testing.assert_array_equal(support, np.isin(np.arange(12), sorted(reachable)))
    # Under Assumption 1 no policy leaves supp rho_E, so J ignores the indicator off it
    M = kl_bound_M(2, 0.1)
    for _ in range(5):
        pi = random_policy(12, 2, rng)
        assert objective_J(mdp, pi, pi_E, support, M) == pytest.approx(
            objective_J(mdp, pi, pi_E, np.ones(12, bool), M), rel=1e-12
        )
    # an explicit mask is returned as given
    mask = np.arange(12) % 3 == 0
    np.testing.assert_array_equal(support_indicator(mdp, pi_E, mask=mask), mask)


# ------------------------------------------------------------------------------------------------
# Appendix B: optimal-policy invariance, as measured
# ------------------------------------------------------------------------------------------------

SOFT_DELTAS = (0.25, 0.1, 1e-2, 1e-3, 1e-4, 1e-6)


@pytest.mark.parametrize(("n_states", "n_actions"), SIZES)
@pytest.mark.parametrize("seed", SEEDS)
def test_appendix_b_soft_optimal_expert_gap_is_positive_and_vanishes_linearly(n_states, n_actions, seed):
    mdp = random_mdp(n_states, n_actions, np.random.default_rng(seed), gamma=0.9)
    deltas = [d for d in SOFT_DELTAS if d <= 1.0 / n_actions]
    rows = dpi.appendix_b_soft_optimal_expert(mdp, deltas)
    gaps = np.array([row.eta_gap for row in rows])
    # (a) with Assumption 1 (delta > 0) the DPI optimum is stochastic and loses original return ...
    assert np.all(gaps > 0.0)
    # ... and pi* is not even J-optimal (the first half of the Appendix B proof fails for delta > 0)
    assert all(row.j_gap > 0.0 for row in rows)
    # the gap shrinks monotonically as delta -> 0, at a linear rate
    assert np.all(np.diff(gaps) < 0.0)
    assert gaps[-1] < 1e-4
    ratio = rows[-2].eta_gap / rows[-1].eta_gap  # delta 1e-4 vs 1e-6
    assert 80.0 < ratio < 120.0
    # (b) the delta = 0 limit pi_E = pi* (full support): DPI returns pi* and the invariance holds
    limit = dpi.appendix_b_soft_optimal_expert(mdp, [0.0])[0]
    assert abs(limit.eta_gap) < 1e-12 and limit.tv_support == 0.0
    # Eq. 23 with pi_E = pi*: J(pi*) = eta(pi*) + M / (1 - gamma) (the paper writes "+ M"; rho_pi is
    # unnormalized, Eq. 2, so the bonus sums to M / (1 - gamma))
    pi_star, _ = optimal_policy_original(mdp)
    j = objective_J(mdp, pi_star, pi_star, np.ones(n_states, bool), 1.0)
    assert j == pytest.approx(original_return(mdp, pi_star) + 1.0 / (1.0 - mdp.gamma), rel=1e-12)


def test_appendix_b_counterexample_restricted_support():
    """(c1) an optimal-plus-noise expert whose demonstrations only cover the decoy state: the M bonus
    on supp rho_E pulls the greedy off-support choice away from the goal whenever M > goal_reward."""
    demo_p0 = np.array([0.0, 1.0, 0.0])
    gaps = {}
    for goal in (1.0, 3.0):
        chain = chain_mdp(gamma=0.9, goal_reward=goal)
        rows = dpi.appendix_b_restricted_support(chain, demo_p0, SOFT_DELTAS)
        gaps[goal] = [row.eta_gap for row in rows]
        for row in rows:
            pi_E = soften_policy(optimal_policy_original(chain)[0], row.delta)
            np.testing.assert_array_equal(support_from_occupancy(chain, pi_E, p0=demo_p0), [False, True, False])
            eta_star = 0.9 * goal / 0.1
            assert row.eta_star == pytest.approx(eta_star)
            expected_gap = eta_star if row.M > goal else 0.0
            assert row.eta_gap == pytest.approx(expected_gap, abs=1e-9)
            if row.M > goal:  # DPI then does worse than the expert it learns from
                assert row.eta_dpi < row.eta_expert - 1.0
        assert rows[-1].eta_gap > 0.0  # fails for small delta, for any reward scale
    # goal_reward = 1 < M for every admissible delta (M >= 2 log 2): the gap is the whole optimum
    np.testing.assert_allclose(gaps[1.0], 9.0, atol=1e-9)
    # goal_reward = 3: holds while M < 3 (delta > 2 e^-3 ~ 0.0996), lost below
    np.testing.assert_allclose(gaps[3.0], [0.0, 0.0, 27.0, 27.0, 27.0, 27.0], atol=1e-9)


def test_appendix_b_counterexample_suboptimal_expert_chain():
    """(c2) a full-support expert preferring the decoy: the gap has the closed form
    gamma g/(1-gamma) (1-delta) / (delta e^{gamma g/(1-gamma)} + 1 - delta) and grows as delta -> 0."""
    chain = chain_mdp(gamma=0.9, goal_reward=1.0)
    bad = one_hot_policy([0, 0, 0], 2)
    deltas = (0.5, 0.1, 1e-2, 1e-3, 1e-4, 1e-6)
    rows = dpi.appendix_b_suboptimal_expert(chain, bad, deltas)
    advantage = 0.9 / 0.1
    for row in rows:
        d = row.delta
        expected = advantage * (1 - d) / (d * math.exp(advantage) + 1 - d)
        assert row.eta_gap == pytest.approx(expected, rel=1e-9)
    gaps = np.array([row.eta_gap for row in rows])
    assert np.all(gaps > 0.0) and np.all(np.diff(gaps) > 0.0)
    limit = dpi.appendix_b_suboptimal_expert(chain, bad, [0.0])[0]
    assert limit.eta_gap == pytest.approx(advantage)  # delta = 0: DPI copies the expert


@pytest.mark.parametrize(("n_states", "n_actions"), SIZES)
def test_appendix_b_counterexample_suboptimal_expert_random(n_states, n_actions):
    mdp = random_mdp(n_states, n_actions, np.random.default_rng(5), gamma=0.9)
    pi_star, _ = optimal_policy_original(mdp)
    bad = one_hot_policy((np.argmax(pi_star, 1) + 1) % n_actions, n_actions)
    expert_gap = original_return(mdp, pi_star) - original_return(mdp, bad)
    assert expert_gap > 0.0
    deltas = [d for d in (0.1, 1e-3, 1e-6) if d <= 1.0 / n_actions] + [0.0]
    rows = dpi.appendix_b_suboptimal_expert(mdp, bad, deltas)
    assert all(row.eta_gap > 1e-3 for row in rows)
    # as delta -> 0 DPI imitates the expert, so the gap tends to the expert's own suboptimality
    assert rows[-2].eta_gap == pytest.approx(expert_gap, abs=1e-3)
    assert rows[-1].eta_gap == pytest.approx(expert_gap, abs=1e-12)


def test_optimal_policy_original_is_bellman_optimal():
    mdp = random_mdp(8, 3, np.random.default_rng(11))
    pi_star, q_star = optimal_policy_original(mdp)
    np.testing.assert_allclose(q_star, mdp.r + mdp.gamma * mdp.P @ q_star.max(axis=1), atol=1e-10)
    rng = np.random.default_rng(12)
    for _ in range(20):
        assert original_return(mdp, pi_star) >= original_return(mdp, random_policy(8, 3, rng)) - 1e-12


def test_main_prints_the_gap_table(capsys):
    dpi.main()
    out = capsys.readouterr().out
    assert "eta gap" in out and "(c1)" in out and "(c2)" in out
