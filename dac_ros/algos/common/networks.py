"""Networks shared by DAC and every baseline: MLPs, the tanh-Gaussian policy (Eq. 12), Q ensembles,
V, the discriminator D_w(s, a) (Theorem 2), the RND support estimator (Eq. 14-15) and the running observation
normaliser of the on-policy baselines (`RunningObsNorm`)."""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from typing import cast

import torch
from torch import nn
from torch.nn import functional as F

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0  # the SAC code's clamp of log std; the paper gives no bounds
OBS_NORM_CLIP = 10.0
"""Standardised observations are clipped to [-10, 10] (RunningObsNorm)."""
OBS_NORM_MIN_VAR = 1e-2
"""Floor of the variance a RunningObsNorm divides by (std >= 0.1: a dimension that has been constant so far,
such as Humanoid's contact forces before the first contact, is not blown up when it first moves)."""


class MLP(nn.Sequential):
    """nn.Sequential whose hidden-to-hidden Linear layers (indices in `hidden_layers`) run under bfloat16
    autocast when `bf16_hidden` is set (AlgoConfig.precision, dac_ros/algos/common/compiled.py); float32 otherwise."""

    bf16_hidden = False

    def __init__(self, *layers: nn.Module, hidden_layers: tuple[int, ...] = ()):
        super().__init__(*layers)
        self.hidden_layers = hidden_layers

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for i, layer in enumerate(self):
            x = bf16_matmul(layer, x) if self.bf16_hidden and i in self.hidden_layers else layer(x)
        return x


def bf16_matmul(layer: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """layer(x) under bfloat16 autocast, returned as float32."""
    with torch.autocast(x.device.type, dtype=torch.bfloat16):
        return layer(x).float()


def set_hidden_bf16(module: nn.Module, on: bool = True) -> None:
    """Run the hidden-to-hidden layers of every MLP and QEnsemble inside `module` in bfloat16."""
    for m in module.modules():
        if isinstance(m, (MLP, QEnsemble)):
            m.bf16_hidden = on


def mlp(
    in_dim: int,
    hidden: tuple[int, ...],
    out_dim: int,
    activation=nn.ReLU,
    out_hidden: bool = False,
    layer_norm: bool = False,
) -> MLP:
    """Feed-forward network: Linear-ReLU blocks then a linear output (Section 5.1: 2x256, ReLU).
    `out_hidden`: the output layer is itself hidden-to-hidden (a policy trunk), so bf16 may apply to it.
    `layer_norm`: a LayerNorm without affine parameters between each hidden Linear and its ReLU
    (DACConfig.critic_layer_norm)."""
    layers: list[nn.Module] = []
    last = in_dim
    for width in hidden:
        layers += [
            nn.Linear(last, width),
            *([nn.LayerNorm(width, elementwise_affine=False)] if layer_norm else []),
            activation(),
        ]
        last = width
    layers.append(nn.Linear(last, out_dim))
    linear = [i for i, m in enumerate(layers) if isinstance(m, nn.Linear)]
    return MLP(*layers, hidden_layers=tuple(linear[1:] if out_hidden else linear[1:-1]))


class EnsembleLinear(nn.Module):
    """`n` independent linear layers evaluated in one batched matmul (twin Q in one kernel; the seeds of an
    ensemble, `stack_seeds`). `init=False` leaves the parameters uninitialised (they are filled by the caller)
    and draws nothing from torch's global RNG. aten's baddbmm; AlgoConfig.linear_backend="onednn" turns it into
    `onednn.OneDNNEnsembleLinear` (one oneDNN GEMM per member, `onednn.set_linear_backend`)."""

    def __init__(self, n: int, in_dim: int, out_dim: int, init: bool = True):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(n, in_dim, out_dim))
        self.bias = nn.Parameter(torch.empty(n, 1, out_dim))
        if init:
            bound = 1.0 / math.sqrt(in_dim)  # nn.Linear's default initialisation, per member
            nn.init.uniform_(self.weight, -bound, bound)
            nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # x: [n, B, in] (or [B, in], broadcast to every member)
        if x.dim() == 2:
            x = x.unsqueeze(0).expand(self.weight.shape[0], -1, -1)
        return torch.baddbmm(self.bias, x, self.weight)


class QEnsemble(nn.Module):
    """`n` Q(s, a) networks; forward returns [n, B]. With `seeds` = E > 0 (set by `stack_seeds`) the n members
    are E seeds' groups of n / E, seed-major: inputs are [E, B, .], each seed's input goes to its own group,
    and forward returns [E, n / E, B]."""

    seeds = 0

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], n: int = 2, layer_norm: bool = False):
        super().__init__()
        dims = [obs_dim + act_dim, *hidden, 1]
        self.layers = nn.ModuleList(EnsembleLinear(n, a, b) for a, b in zip(dims[:-1], dims[1:]))
        self.n = n
        self.layer_norm = layer_norm
        """A LayerNorm without affine parameters before each hidden ReLU (DACConfig.critic_layer_norm)."""

    bf16_hidden = False
    """Hidden-to-hidden layers under bfloat16 autocast (set_hidden_bf16)."""

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        x = torch.cat([obs, act], dim=-1)
        if self.seeds:  # [E, B, d] -> [E * q, B, d]: seed e's input for each of its q members
            e, q = self.seeds, self.n // self.seeds
            x = x.unsqueeze(1).expand(e, q, *x.shape[1:]).reshape(self.n, *x.shape[1:])
        for i, layer in enumerate(self.layers[:-1]):
            x = bf16_matmul(layer, x) if self.bf16_hidden and i > 0 else layer(x)
            x = F.relu(F.layer_norm(x, x.shape[-1:]) if self.layer_norm else x)
        out = self.layers[-1](x).squeeze(-1)
        return out.reshape(self.seeds, self.n // self.seeds, *out.shape[1:]) if self.seeds else out


class RunningObsNorm(nn.Module):
    """Running mean and variance of observations and the clipped standardisation
    clip((s - mean) / sqrt(max(var, OBS_NORM_MIN_VAR)), -OBS_NORM_CLIP, OBS_NORM_CLIP).

    The statistics are buffers (float64 `count`, `mean`, `var`: the population variance of every state
    passed to `update` so far), so they are part of the owning network's state_dict: saved in checkpoints
    and packed with the policy weights an actor receives (dac_ros/weights.py). `update` merges a batch with
    Chan et al.'s parallel formula. Before any update the map is the identity clipped to +-10. `forward`
    uses the statistics cast to the input's dtype first, so a copy holding them as float32 (an actor's,
    unpacked from the weights) computes the same output bit for bit."""

    count: torch.Tensor
    mean: torch.Tensor
    var: torch.Tensor

    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))

    @torch.no_grad()
    def update(self, obs: torch.Tensor) -> None:
        """Merge the states `obs` ([B, dim]) into the running statistics."""
        x = obs.detach().reshape(-1, self.dim).to(self.mean.device, torch.float64)
        n_b = x.shape[0]
        if n_b == 0:
            return
        mean_b, var_b = x.mean(0), x.var(0, unbiased=False)
        n = self.count
        total = n + n_b
        delta = mean_b - self.mean
        m2 = self.var * n + var_b * n_b + delta.pow(2) * (n * n_b / total)
        self.mean.add_(delta * (n_b / total))
        self.var.copy_(m2 / total)
        self.count.copy_(total)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        mean, var = self.mean.to(obs.dtype), self.var.to(obs.dtype)
        return ((obs - mean) / var.clamp_min(OBS_NORM_MIN_VAR).sqrt()).clamp(-OBS_NORM_CLIP, OBS_NORM_CLIP)


class VNetwork(nn.Module):
    """State value V_phi(s) (Eq. 9). `obs_norm`: s is standardised by its own RunningObsNorm first (the
    on-policy baselines update it with the same states as their policy's, so V and pi see the same inputs)."""

    def __init__(self, obs_dim: int, hidden: tuple[int, ...], obs_norm: bool = False, layer_norm: bool = False):
        super().__init__()
        self.net = mlp(obs_dim, hidden, 1, layer_norm=layer_norm)
        self.obs_norm = RunningObsNorm(obs_dim) if obs_norm else None

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if self.obs_norm is not None:
            obs = self.obs_norm(obs)
        return self.net(obs).squeeze(-1)


class TanhGaussianPolicy(nn.Module):
    """pi_theta(a|s): Gaussian with state-dependent mean and std, squashed by tanh and scaled to the
    action bounds. Sampling is reparameterised, a = f_theta(eps; s) (Eq. 12).

    `obs_norm`: the states are standardised by a RunningObsNorm (buffers `obs_norm.*`, which travel with the
    weights) before the trunk; the on-policy baselines' `cfg.obs_norm`."""

    action_scale: torch.Tensor
    action_bias: torch.Tensor

    def __init__(
        self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], action_low, action_high, obs_norm: bool = False
    ):
        super().__init__()
        self.trunk = mlp(obs_dim, hidden[:-1], hidden[-1], out_hidden=True) if len(hidden) > 1 else nn.Identity()
        trunk_out = hidden[-1] if len(hidden) > 1 else obs_dim
        self.head = nn.Linear(trunk_out, 2 * act_dim)
        self.obs_dim, self.act_dim, self.hidden = obs_dim, act_dim, tuple(hidden)
        low = torch.tensor(action_low, dtype=torch.float32)
        high = torch.tensor(action_high, dtype=torch.float32)
        self.register_buffer("action_scale", (high - low) / 2.0)
        self.register_buffer("action_bias", (high + low) / 2.0)
        self.obs_norm = RunningObsNorm(obs_dim) if obs_norm else None

    def _dist_params(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.obs_norm is not None:
            obs = self.obs_norm(obs)
        h = self.trunk(obs)
        if not isinstance(self.trunk, nn.Identity):
            h = F.relu(h)
        mean, log_std = self.head(h).chunk(2, dim=-1)
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def forward(
        self,
        obs: torch.Tensor,
        deterministic: bool = False,
        generator: torch.Generator | None = None,
        eps: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Returns (action, log pi(action|s)); deterministic uses the mean (log pi is then of the mean)."""
        action, log_prob, _, _ = self.sample(obs, deterministic, generator, eps)
        return action, log_prob

    def sample(
        self,
        obs: torch.Tensor,
        deterministic: bool = False,
        generator: torch.Generator | None = None,
        eps: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(action, log pi(action|s), pre-tanh mean, log std) from one forward pass. `eps`: the standard
        normals of Eq. 12, drawn beforehand (the compiled update, dac_ros/algos/common/compiled.py); else drawn here."""
        mean, log_std = self._dist_params(obs)
        std = log_std.exp()
        if deterministic:
            u = mean
        else:
            if eps is None:
                eps = normal_draws(mean, generator)
            u = mean + std * eps  # Eq. 12: a = f_theta(eps; s)
        y = torch.tanh(u)
        # Gaussian log-density of u minus the log-Jacobian of a = scale * tanh(u) + bias.
        log_prob = (-0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        log_prob = log_prob - (2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))).sum(-1)
        log_prob = log_prob - torch.log(self.action_scale).sum()
        return y * self.action_scale + self.action_bias, log_prob, mean, log_std

    def log_prob(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """log pi(action|s) of given actions (used by behaviour cloning and tests)."""
        mean, log_std = self._dist_params(obs)
        y = ((action - self.action_bias) / self.action_scale).clamp(-1 + 1e-6, 1 - 1e-6)
        u = torch.atanh(y)
        std = log_std.exp()
        log_prob = (-0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        log_prob = log_prob - (2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))).sum(-1)
        return log_prob - torch.log(self.action_scale).sum()


class EvalAveragedPolicy(nn.Module):
    """A policy and the Polyak average of its parameters (config.DACConfig.eval_policy_tau) as one module: sampled
    (training) actions come from `live`, deterministic (evaluation, Section 5.1) actions from `average`. Its
    state_dict is live's tensors, then average's ("live.*", "average.*"): the weights an actor of such a run loads
    (the layout's arch says `"eval_average": true`)."""

    def __init__(self, live: nn.Module, average: nn.Module):
        super().__init__()
        self.live, self.average = live, average

    def forward(
        self,
        obs: torch.Tensor,
        deterministic: bool = False,
        generator: torch.Generator | None = None,
        eps: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        return (self.average if deterministic else self.live)(obs, deterministic, generator, eps)


def normal_draws(like: torch.Tensor, generator: torch.Generator | list[torch.Generator] | None) -> torch.Tensor:
    """Standard normals shaped like `like`. A list of E generators (an ensemble, `like` is [E, ...]): seed e's
    draws come from generator e, shaped like[e], so member e consumes the numbers that seed e alone would."""
    if isinstance(generator, (list, tuple)):
        return torch.stack(
            [torch.randn(like.shape[1:], generator=g, dtype=like.dtype, device=like.device) for g in generator]
        )
    return torch.randn(like.shape, generator=generator, dtype=like.dtype, device=like.device)


class DeterministicPolicy(nn.Module):
    """mu(s) in the action bounds (DDPG-style actors)."""

    action_scale: torch.Tensor
    action_bias: torch.Tensor

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], action_low, action_high):
        super().__init__()
        self.net = mlp(obs_dim, hidden, act_dim)
        self.obs_dim, self.act_dim, self.hidden = obs_dim, act_dim, tuple(hidden)
        low = torch.tensor(action_low, dtype=torch.float32)
        high = torch.tensor(action_high, dtype=torch.float32)
        self.register_buffer("action_scale", (high - low) / 2.0)
        self.register_buffer("action_bias", (high + low) / 2.0)

    def forward(self, obs: torch.Tensor, deterministic: bool = True, generator=None):
        return torch.tanh(self.net(obs)) * self.action_scale + self.action_bias, None


class Discriminator(nn.Module):
    """D_w(s, a) in (0, 1), returned as its logit log D/(1-D). Trained per Theorem 2 with policy actions
    labelled 1 and expert actions labelled 0, so the optimal logit equals log pi(a|s)/pi_E(a|s).

    `obs_norm`: s is standardised by its own RunningObsNorm first (the on-policy baselines' occupancy
    discriminator; its owner updates the statistics)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], obs_norm: bool = False):
        super().__init__()
        self.net = mlp(obs_dim + act_dim, hidden, 1)
        self.obs_norm = RunningObsNorm(obs_dim) if obs_norm else None

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        if self.obs_norm is not None:
            obs = self.obs_norm(obs)
        return self.net(torch.cat([obs, act], dim=-1)).squeeze(-1)


def discriminator_loss(logit_policy: torch.Tensor, logit_expert: torch.Tensor) -> torch.Tensor:
    """Theorem 2: maximise E_pi[log D] + E_piE[log(1 - D)], i.e. minimise the binary cross-entropy
    with label 1 for policy actions and 0 for expert actions (stable logit form). Means over the last axis:
    a scalar for [B] logits, one loss per seed for an ensemble's [E, B]."""
    return F.softplus(-logit_policy).mean(-1) + F.softplus(logit_expert).mean(-1)


class RNDSupport(nn.Module):
    """Random-network-distillation estimate of 1[s in supp rho_E] (Eq. 14-15).

    A fixed random label network f and a predictor f_hat trained on demonstration states (Eq. 14);
    the indicator is exp(-mu * ||f_hat(s) - f(s)||^2) (Eq. 15). States are standardised with the
    demonstration mean and std first (interpretation: the paper is silent on scaling)."""

    obs_mean: torch.Tensor
    obs_std: torch.Tensor

    def __init__(self, obs_dim: int, hidden: tuple[int, ...], out_dim: int = 1, normalize: bool = True):
        super().__init__()
        self.label = mlp(obs_dim, hidden, out_dim)
        self.predictor = mlp(obs_dim, hidden, out_dim)
        for p in self.label.parameters():
            p.requires_grad_(False)
        self.normalize = normalize
        self.register_buffer("obs_mean", torch.zeros(obs_dim))
        self.register_buffer("obs_std", torch.ones(obs_dim))

    def _scaled(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.obs_mean) / self.obs_std if self.normalize else obs

    def prediction_error(self, obs: torch.Tensor) -> torch.Tensor:
        """||f_hat(s; psi) - f(s)||^2 per state (the quantity of Eq. 14 and Eq. 15)."""
        x = self._scaled(obs)
        return (self.predictor(x) - self.label(x)).pow(2).sum(-1)

    def fit(
        self,
        demo_obs: torch.Tensor,
        epochs: int,
        lr: float,
        batch_size: int,
        generator: torch.Generator | None = None,
        window: int = 5,
        min_gain: float = 0.1,
        on_epoch: Callable[[int, int, float], None] | None = None,
    ) -> list[float]:
        """Eq. 14: psi* = argmin 1/N sum ||f_hat(s_i; psi) - f(s_i)||^2 over the demonstration states.

        At most `epochs` epochs: the fit stops once the mean epoch loss of the last `window` epochs is less
        than `min_gain` (10%) below that of the `window` before (converged; interpretation: the paper gives
        no schedule, and on Hopper's demonstrations the loss is flat from about epoch 20 of 200, so the
        remaining epochs only cost time). `window=0` runs every epoch. Deterministic for a given generator.
        `on_epoch(k, epochs, loss)` is called after each epoch k (1-based) with its mean loss (the progress line)."""
        if self.normalize:
            self.obs_mean.copy_(demo_obs.mean(0))
            self.obs_std.copy_(demo_obs.std(0).clamp_min(1e-6))
        opt = torch.optim.Adam(self.predictor.parameters(), lr=lr)
        n = demo_obs.shape[0]
        losses = []
        for epoch in range(epochs):
            perm = torch.randperm(n, generator=generator, device=demo_obs.device)
            total: torch.Tensor | float = 0.0
            for start in range(0, n, batch_size):
                idx = perm[start : start + batch_size]
                loss = self.prediction_error(demo_obs[idx]).mean()
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                total += loss.detach() * idx.numel()
            losses.append(float(total) / n)
            if on_epoch is not None:
                on_epoch(epoch + 1, epochs, losses[-1])
            if window > 0 and len(losses) >= 2 * window:
                recent, before = sum(losses[-window:]), sum(losses[-2 * window : -window])
                if recent > (1.0 - min_gain) * before:
                    break
        return losses

    def forward(self, obs: torch.Tensor, mu: float) -> torch.Tensor:
        """Eq. 15: 1[s in supp rho_E] ~ exp(-mu * ||f_hat(s) - f(s)||^2)."""
        return torch.exp(-mu * self.prediction_error(obs))


def polyak_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """target <- (1 - tau) target + tau source, in place, one fused call per parameter list."""
    with torch.no_grad():
        t: list[torch.Tensor] = list(target.parameters())
        s: list[torch.Tensor] = list(source.parameters())
        torch._foreach_lerp_(t, s, tau)


# ---- seed ensembles: E single-seed modules as one module with a seed axis in front ----------------------------


def stack_seeds(members: list[nn.Module]) -> nn.Module:
    """One module computing E single-seed modules of the same structure at once (inputs and outputs get a seed
    axis in front: [E, B, .]). Every nn.Linear becomes an EnsembleLinear over the E seeds (weight [E, in, out],
    slice e = member e's weight transposed), every EnsembleLinear of q members one of E * q (seed-major), a
    QEnsemble learns its `seeds`, an RNDSupport's standardisation buffers become [E, 1, obs]; other buffers (the
    action bounds) are shared and must be equal. Parameters keep their members' requires_grad."""
    n = len(members)
    ens = copy.deepcopy(members[0])
    for name, m in members[0].named_modules():
        parts = [mm.get_submodule(name) if name else mm for mm in members]
        if isinstance(m, RunningObsNorm):
            raise ValueError("stack_seeds: a RunningObsNorm (the on-policy baselines' obs_norm) has no seed axis")
        if isinstance(m, (nn.Linear, EnsembleLinear)):
            if isinstance(m, nn.Linear):
                new = EnsembleLinear(n, m.in_features, m.out_features, init=False)
                linears = cast(list[nn.Linear], parts)  # the members share m's structure
                w = torch.stack([p.weight.detach().t() for p in linears])
                b = torch.stack([p.bias.detach().unsqueeze(0) for p in linears])
            else:
                q, a, o = m.weight.shape
                new = EnsembleLinear(n * q, a, o, init=False)
                ensembles = cast(list[EnsembleLinear], parts)
                w = torch.cat([p.weight.detach() for p in ensembles])
                b = torch.cat([p.bias.detach() for p in ensembles])
            with torch.no_grad():
                new.weight.copy_(w)
                new.bias.copy_(b)
            new.requires_grad_(m.weight.requires_grad)
            parent, _, child = name.rpartition(".")
            setattr(ens.get_submodule(parent) if parent else ens, child, new.to(m.weight.device))
        elif isinstance(m, QEnsemble):
            target = ens.get_submodule(name) if name else ens
            assert isinstance(target, QEnsemble)
            target.n, target.seeds = m.n * n, n
        elif isinstance(m, RNDSupport):
            target = ens.get_submodule(name) if name else ens
            for buf in ("obs_mean", "obs_std"):
                setattr(target, buf, torch.stack([getattr(p, buf).unsqueeze(0) for p in parts]))
    return ens


def member_views(ens: nn.Module, skeleton: nn.Module) -> dict[str, Callable[[torch.Tensor, int], torch.Tensor]]:
    """For every key of `skeleton.state_dict()` (a single-seed module of `ens`'s structure, `stack_seeds`), a
    function (tensor of ens under that key, or one shaped like it, e) -> view of seed e's slice in the skeleton's
    shape. Views, so `copy_` into one writes seed e's part of the ensemble tensor."""
    views: dict[str, Callable[[torch.Tensor, int], torch.Tensor]] = {}
    for key, s in skeleton.state_dict().items():
        prefix, _, attr = key.rpartition(".")
        owner = ens.get_submodule(prefix) if prefix else ens
        single = skeleton.get_submodule(prefix) if prefix else skeleton
        if isinstance(owner, EnsembleLinear) and isinstance(single, nn.Linear):
            views[key] = (lambda t, e: t[e].t()) if attr == "weight" else (lambda t, e: t[e, 0])
        elif isinstance(owner, EnsembleLinear):
            assert isinstance(single, EnsembleLinear)  # of a QEnsemble's q members

            def rows(t, e, q=single.weight.shape[0]):
                return t[e * q : (e + 1) * q]

            views[key] = rows
        elif tuple(ens.state_dict()[key].shape) == tuple(s.shape):
            views[key] = lambda t, e: t  # shared (the action bounds)
        else:

            def sliced(t, e, shape=tuple(s.shape)):
                return t[e].view(shape)

            views[key] = sliced
    return views
