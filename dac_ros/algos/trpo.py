"""Trust Region Policy Optimization (Schulman et al. 2015), the policy step of the GAIL code the paper ran
for its on-policy baselines (GAIL, POfD, POfD+BC; `dac_ros.algos.onpolicy`): the surrogate, the KL of the
trust region, conjugate gradient on Fisher-vector products and the backtracking line search."""

from __future__ import annotations

import torch
from torch import nn
from torch.nn.utils import parameters_to_vector, vector_to_parameters

from dac_ros.algos.base import Stats


def surrogate_objective(logp: torch.Tensor, logp_old: torch.Tensor, advantages: torch.Tensor) -> torch.Tensor:
    """TRPO's surrogate L(theta) = E[pi(a|s) / pi_old(a|s) * A] (Schulman et al. 2015, Eq. 14)."""
    return ((logp - logp_old).exp() * advantages).mean()


def gaussian_kl(
    mean_old: torch.Tensor, log_std_old: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor
) -> torch.Tensor:
    """Mean over states of KL(N_old || N) of diagonal Gaussians. tanh and the affine action map are
    bijections, so this is also the KL of the squashed TanhGaussianPolicy distributions."""
    var_old, var = (2 * log_std_old).exp(), (2 * log_std).exp()
    kl = log_std - log_std_old + (var_old + (mean_old - mean).pow(2)) / (2 * var) - 0.5
    return kl.sum(-1).mean()


def flat_grad(y: torch.Tensor, params: list[nn.Parameter], **kwargs) -> torch.Tensor:
    grads = torch.autograd.grad(y, params, **kwargs)
    return torch.cat([g.reshape(-1) for g in grads])


def conjugate_gradient(fvp, b: torch.Tensor, iters: int) -> torch.Tensor:
    """Solve F x = b by `iters` conjugate-gradient steps (no host sync: degenerate steps become no-ops)."""
    x = torch.zeros_like(b)
    r, p = b.clone(), b.clone()
    rr = r @ r
    for _ in range(iters):
        Ap = fvp(p)
        pAp = p @ Ap
        alpha = torch.where(pAp > 0, rr / pAp.clamp_min(1e-30), torch.zeros_like(rr))
        x = x + alpha * p
        r = r - alpha * Ap
        rr_new = r @ r
        beta = torch.where(rr > 0, rr_new / rr.clamp_min(1e-30), torch.zeros_like(rr))
        p = r + beta * p
        rr = rr_new
    return x


def trpo_step(
    params: list[nn.Parameter], objective, kl, max_kl: float, cg_iters: int, damping: float, line_search_steps: int
) -> Stats:
    """One TRPO update of `params` (Schulman et al. 2015, Appendix C): maximise objective() subject to
    kl() <= max_kl, both closures evaluated at the current parameters.

    g = grad L; x ~ F^-1 g by conjugate gradient with Fisher-vector products F v = grad(grad(KL) . v) + damping v;
    full step s = sqrt(2 delta / x'Fx) x (so 0.5 s'Fs = delta); then the first fraction 1/2^k of s with
    KL <= 1.5 delta and L improved is taken (none: parameters unchanged).

    A natural step that is not finite (g, x or x'Fx NaN or infinite: an ill-conditioned Fisher matrix, e.g.
    of a policy saturated by unscaled states) is refused before the line search: the parameters stay as they
    were and "trpo/nonfinite" is 1. Nothing of a refused or rejected step reaches the parameters: theta_old
    itself is written back, not theta_old + 0 * s (NaN for a NaN s). No host sync: the checks are tensors."""
    objective_old = objective()
    g = flat_grad(objective_old, params)
    kl_grad = flat_grad(kl(), params, create_graph=True)

    def fvp(v: torch.Tensor) -> torch.Tensor:
        return flat_grad(kl_grad @ v, params, retain_graph=True) + damping * v

    x = conjugate_gradient(fvp, g, cg_iters)
    shs = 0.5 * (x @ fvp(x)).detach()
    fullstep = (x * torch.sqrt(max_kl / shs.clamp_min(1e-12))).detach()
    finite = torch.isfinite(g).all() & torch.isfinite(shs) & torch.isfinite(fullstep).all()
    fullstep = torch.where(finite, fullstep, torch.zeros_like(fullstep))  # refused: every fraction is theta_old
    expected_improve = g.detach() @ fullstep
    objective_old = objective_old.detach()
    with torch.no_grad():
        theta_old = parameters_to_vector(params).clone()
        fracs = 0.5 ** torch.arange(line_search_steps, dtype=theta_old.dtype, device=theta_old.device)
        improves, kls = [], []
        for k in range(line_search_steps):
            vector_to_parameters(theta_old + fracs[k] * fullstep, params)
            improves.append(objective() - objective_old)
            kls.append(kl())
        improve, kl_values = torch.stack(improves), torch.stack(kls)
        accept = (improve > 0) & (kl_values <= 1.5 * max_kl) & torch.isfinite(improve) & torch.isfinite(kl_values)
        first = torch.argmax(accept.to(torch.int32))  # the largest accepted fraction
        theta_new = theta_old + fracs[first] * fullstep
        taken = accept.any() & finite & torch.isfinite(theta_new).all()
        vector_to_parameters(torch.where(taken, theta_new, theta_old), params)
        frac = torch.where(taken, fracs[first], torch.zeros_like(fracs[0]))
    return {
        "trpo/step_fraction": frac,
        "trpo/kl": torch.where(taken, kl_values[first], torch.zeros_like(frac)),
        "trpo/improve": torch.where(taken, improve[first], torch.zeros_like(frac)),
        "trpo/expected_improve": expected_improve,
        "trpo/accepted": taken.float(),
        "trpo/nonfinite": (~finite).float(),
    }
