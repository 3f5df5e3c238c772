"""The one algorithm contract: the training core, the nodes, the evaluation protocol and the
benchmarks treat DAC and every baseline alike through it."""

from __future__ import annotations

import copy
import time
import types
from collections.abc import Callable, Sequence
from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn

from dac_ros.algos.common.compiled import UpdateRunner, release_compile_workers
from dac_ros.algos.common.onednn import check_linear_backend
from dac_ros.algos.common.replay import ReplayBuffer
from dac_ros.config import AlgoConfig
from dac_ros.envs import EnvSpec
from dac_ros.machine import check_precision
from dac_ros.numerics import flush_denormals
from dac_ros.run.checkpoint import optimizer_from_flat, optimizer_to_flat
from dac_ros.types import Batch, Demonstrations, Transition
from dac_ros.weights import pack_module

Stats = dict[str, torch.Tensor]
"""Scalar tensors per update; converted to floats only when logged (no sync per update)."""


def resolve_device(device: str) -> torch.device:
    """'auto' picks CUDA when present, else the CPU."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


def make_adam(params, lr: float) -> torch.optim.Adam:
    params = list(params)
    try:  # the fused kernel is several times faster for many small tensors, CPU and CUDA alike
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):
        return torch.optim.Adam(params, lr=lr)


def discriminator_step(
    discriminator: nn.Module,
    optimizer: torch.optim.Optimizer,
    policy_obs: torch.Tensor,
    policy_actions: torch.Tensor,
    expert_obs: torch.Tensor,
    expert_actions: torch.Tensor,
) -> Stats:
    """One Adam step on the discriminator BCE (Theorem 2): policy pairs label 1, expert pairs label 0.
    The occupancy discriminators of GAIL and POfD (DAC's is a loss of its graph_step)."""
    from dac_ros.algos.common.networks import discriminator_loss

    logit_policy = discriminator(policy_obs, policy_actions)
    logit_expert = discriminator(expert_obs, expert_actions)
    loss = discriminator_loss(logit_policy, logit_expert)  # one per seed for an ensemble: summed, never averaged
    optimizer.zero_grad(set_to_none=True)
    loss.sum().backward()
    optimizer.step()
    accuracy = 0.5 * ((logit_policy > 0).float().mean(-1) + (logit_expert < 0).float().mean(-1))
    return {"loss/discriminator": loss.detach(), "discriminator/accuracy": accuracy.detach()}


class Algorithm:
    """Base of every algorithm. Subclasses define the networks in __init__ and `update`."""

    name: ClassVar[str] = ""
    config_cls: ClassVar[type[AlgoConfig]] = AlgoConfig
    uses_demonstrations: ClassVar[bool] = False
    """True when the algorithm needs D_E before training (set_demonstrations)."""
    supports_ensemble: ClassVar[bool] = False
    """True when `seeds` may hold several seeds (SAC, DAC: docs/algorithm.md, "Many seeds in one process")."""
    fit_progress: Callable[[int, int, float], None] | None = None
    """Told (epoch k, epochs, mean loss) after each epoch of a fit in `set_demonstrations` (DAC's support
    estimate, Eq. 14): the run's progress line (dac_ros/run/phases.py). None: nobody listens."""

    def __init__(self, spec: EnvSpec, cfg: AlgoConfig, seed: int = 0, seeds: Sequence[int] | None = None):
        """`seeds`: E seeds trained as one vectorised model (E = 1, the default, is `[seed]`: no seed axis).
        Each seed keeps its own generator, replay and demonstration set; networks get a seed axis in front."""
        flush_denormals()  # before the first tensor op: dac_ros/numerics.py
        self.seeds = [int(s) for s in seeds] if seeds is not None else [seed]
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"{type(self).__name__}: seeds must be distinct and at least one, got {self.seeds}")
        self.n_seeds = len(self.seeds)
        if self.n_seeds > 1 and not self.supports_ensemble:
            raise ValueError(
                f"{self.name} trains one seed per process; several seeds in one model "
                f"(seeds={self.seeds}) need sac or dac"
            )
        seed = self.seeds[0]
        self.spec, self.cfg, self.seed = spec, cfg, seed
        self.obs_dim, self.act_dim = spec.obs_dim, spec.act_dim
        self.action_low, self.action_high = spec.action_low, spec.action_high
        self.device = resolve_device(cfg.device)
        check_precision(cfg.precision, self.device)
        check_linear_backend(cfg.linear_backend, self.device)
        if (
            cfg.compile or cfg.precision != "fp32" or cfg.linear_backend != "aten" or hasattr(self, "graph_step")
        ):  # dac_ros/algos/common/compiled.py: wraps
            self.update = UpdateRunner(self, self.update)  # type: ignore[method-assign]  # (graph_step: eager too)
        torch.manual_seed(seed)
        self.generators = [torch.Generator(device=self.device).manual_seed(s) for s in self.seeds]
        """One generator per seed: its replay sampling, demonstration sampling and policy noise."""
        self.generator: Any = self.generators[0] if self.n_seeds == 1 else self.generators
        """E = 1: the generator; E > 1: the list, which the policy's sampling draws from seed by seed."""
        self.replays = [self.make_replay() for _ in self.seeds]
        self.replay = self.replays[0] if self.n_seeds == 1 else None
        self.demo_sets: list[Batch | None] = [None] * self.n_seeds
        """D_E as tensors per seed, for the algorithms that sample it (part of the state)."""
        self.skeletons: dict[str, nn.Module] = {}
        """E > 1: a single-seed module per network (the layout of one seed's slice; `member_module`)."""
        self.updates = 0
        self.policy: nn.Module

    @property
    def demos(self) -> Batch | None:
        """D_E as tensors (E = 1; an ensemble keeps one set per seed in `demo_sets`)."""
        if self.n_seeds != 1:
            raise AttributeError("an ensemble keeps its demonstration sets per seed in demo_sets")
        return self.demo_sets[0]

    @demos.setter
    def demos(self, value: Batch | None) -> None:
        if self.n_seeds != 1:
            raise AttributeError("an ensemble keeps its demonstration sets per seed in demo_sets")
        self.demo_sets[0] = value

    # ---- the seed axis ------------------------------------------------------------------------------
    def add_networks(self, build: Callable[[], dict[str, nn.Module]]) -> None:
        """Set the networks `build()` makes as attributes. E = 1: built once, under torch's global RNG seeded
        with the seed (as always). E > 1: built once per seed e with the global RNG seeded with seed e, so each
        seed's networks start exactly as that seed's alone would, then stacked (`networks.stack_seeds`)."""
        from dac_ros.algos.common.networks import stack_seeds

        if self.n_seeds == 1:
            built = build()
        else:
            per_seed = []
            for s in self.seeds:
                torch.manual_seed(s)
                per_seed.append(build())
            self.skeletons = {k: copy.deepcopy(v).to(self.device) for k, v in per_seed[0].items()}
            built = {k: stack_seeds([p[k] for p in per_seed]) for k in per_seed[0]}
        for k, m in built.items():
            setattr(self, k, m.to(self.device))

    @property
    def seed_shape(self) -> tuple[int, ...]:
        """Shape of one value per seed: () for E = 1, (E,) for an ensemble."""
        return () if self.n_seeds == 1 else (self.n_seeds,)

    def per_seed(self, draw: Callable[[int], Any]) -> Any:
        """draw(0) for E = 1; for an ensemble draw(e) for each seed e in turn, stacked on a new first axis
        (tensors, or Batches field by field): seed e's draws use seed e's generator and data only."""
        if self.n_seeds == 1:
            return draw(0)
        parts = [draw(e) for e in range(self.n_seeds)]
        if isinstance(parts[0], Batch):
            return Batch(*(torch.stack(f) for f in zip(*parts)))
        return torch.stack(parts)

    def make_replay(self):
        """The transition store of this algorithm (uniform replay D of cfg.replay_size by default; the
        on-policy algorithms keep one rollout, DDPGfD a prioritised buffer)."""
        return ReplayBuffer(self.obs_dim, self.act_dim, self.cfg.replay_size, self.device)

    # ---- data ---------------------------------------------------------------------------------
    def set_demonstrations(self, demos: Demonstrations) -> dict[str, float]:
        """Give the algorithm D_E (called once before training); returns summary statistics."""
        return {}

    def observe(self, transition: Transition) -> None:
        """Store one environment transition."""
        assert self.replay is not None, "an ensemble stores per seed (replays)"
        self.replay.add_transition(transition)

    def updates_due(self, env_steps: int) -> int:
        """Updates to run after the `env_steps`-th transition (K per step after warm-up)."""
        assert self.replay is not None, "an ensemble keeps one replay per seed (replays)"
        if env_steps < self.cfg.warmup_steps or len(self.replay) < self.cfg.batch_size:
            return 0
        return self.cfg.updates_per_step

    def sample(self) -> Batch:
        """A batch of replay D per seed ([B, .], or [E, B, .] for an ensemble)."""
        return self.per_seed(lambda e: self.replays[e].sample(self.cfg.batch_size, self.generators[e]))

    # ---- learning -----------------------------------------------------------------------------
    def update(self, batch: Batch | None = None) -> Stats:
        """One gradient update on `batch` (sampled from replay when None)."""
        raise NotImplementedError

    # ---- compile=true: the compile at start-up, not at the first update ----------------------------------
    def warm_up(self) -> float | None:
        """Compile the update now (compile=true), on synthetic data, and leave every piece of state as it was:
        parameters and buffers, optimiser state, free tensors, every generator and torch's global RNG, replay,
        D_E and the counters. The learner node calls it before it spins, so the 30-70 s of a cold compile never
        block its executor at the first transition. Returns the seconds it took; None when nothing compiles
        (eager, or already compiled). The first real update then runs the graph compiled here. Inductor's
        compile workers are shut down after it (`compiled.release_compile_workers`)."""
        runner = self.update
        if not self.cfg.compile or not isinstance(runner, UpdateRunner) or runner.fn is not None:
            return None
        saved = self._volatile_state()
        gen = torch.Generator().manual_seed(0)  # the synthetic data's own stream: no generator of the run moves
        b = self.cfg.batch_size
        low, high = (torch.tensor(np.asarray(x, dtype=np.float32)) for x in (self.action_low, self.action_high))
        obs = torch.randn(b + 1, self.obs_dim, generator=gen)
        synthetic = Batch(
            obs[:-1],
            low + (high - low) * torch.rand(b, self.act_dim, generator=gen),
            torch.zeros(b),
            obs[1:],
            torch.zeros(b),
        )
        replays, replay, demo_sets = self.replays, self.replay, self.demo_sets
        try:
            self.replays = [self.warm_up_replay(synthetic) for _ in self.seeds]
            self.replay = self.replays[0] if self.n_seeds == 1 else None
            self.demo_sets = [d if d is not None else Batch(*(t.to(self.device) for t in synthetic)) for d in demo_sets]
            t = time.perf_counter()
            runner()
            return time.perf_counter() - t
        finally:
            self.replays, self.replay, self.demo_sets = replays, replay, demo_sets
            self._restore_volatile_state(saved)
            release_compile_workers()

    def warm_up_replay(self, data: Batch):
        """A replay of this algorithm's kind holding the transitions of `data` (for warm_up)."""
        replay = self.make_replay()
        for i in range(data.obs.shape[0]):
            replay.add(data.obs[i], data.actions[i], float(data.rewards[i]), data.next_obs[i], bool(data.dones[i]))
        return replay

    def _volatile_state(self) -> dict[str, Any]:
        """Copies of everything an update changes (warm_up)."""
        opt_state = {
            name: {
                id(p): {k: v.clone() if torch.is_tensor(v) else v for k, v in opt.state[p].items()}
                for g in opt.param_groups
                for p in g["params"]
                if opt.state.get(p)
            }
            for name, opt in self.optimizers().items()
        }
        return {
            "modules": {
                n: {k: v.detach().clone() for k, v in m.state_dict(keep_vars=True).items()}
                for n, m in self.modules().items()
            },
            "optimizers": opt_state,
            "extra": {n: v.detach().clone() for n, v in self.extra_tensors().items()},
            "generators": [g.get_state() for g in self.generators],
            "torch": torch.get_rng_state(),
            "plain": {k: v for k, v in vars(self).items() if isinstance(v, (bool, int, float))},
        }

    def _restore_volatile_state(self, saved: dict[str, Any]) -> None:
        """Put back what _volatile_state copied, in place (the tensors keep their identity). Optimiser state
        an update created stays, zeroed: step 0 with zero moments is what Adam's first step starts from."""
        with torch.no_grad():
            for n, m in self.modules().items():
                for k, v in m.state_dict(keep_vars=True).items():
                    v.copy_(saved["modules"][n][k])
            for name, opt in self.optimizers().items():
                before = saved["optimizers"][name]
                for g in opt.param_groups:
                    for p in g["params"]:
                        for k, v in opt.state.get(p, {}).items():
                            old = before.get(id(p), {}).get(k)
                            if torch.is_tensor(v) and old is not None:
                                v.copy_(old)
                            elif torch.is_tensor(v):
                                v.zero_()
                            else:
                                opt.state[p][k] = old if old is not None else type(v)(0)
            for n, v in self.extra_tensors().items():
                v.copy_(saved["extra"][n])
        for gen, state in zip(self.generators, saved["generators"]):
            gen.set_state(state)
        torch.set_rng_state(saved["torch"])
        for k, v in saved["plain"].items():
            setattr(self, k, v)

    # ---- acting -------------------------------------------------------------------------------
    def policy_arch(self) -> dict[str, Any]:
        """What an actor needs to rebuild the policy network (checked when weights arrive); `"eval_average": true`
        where evaluation acts with the policy's Polyak average (`policy_parts`)."""
        arch = {
            "kind": type(self.policy).__name__,
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "hidden": list(self.cfg.hidden),
        }
        if len(self.policy_parts()) > 1:
            arch["eval_average"] = True
        return arch

    def policy_parts(self) -> list[str]:
        """The networks whose tensors the policy weights carry, in order: ["policy"], or ["policy",
        "policy_average"] where the algorithm keeps an average for evaluation (config.DACConfig.eval_policy_tau;
        the actor then holds a networks.EvalAveragedPolicy)."""
        averaged = isinstance(getattr(self, "policy_average", None), nn.Module)
        return ["policy", "policy_average"] if averaged else ["policy"]

    def policy_module(self, nets: dict[str, nn.Module] | None = None) -> nn.Module:
        """The module an actor loads, of `nets` (this algorithm's networks by default; the skeletons for one seed's
        layout): the policy, or the policy and its average as one networks.EvalAveragedPolicy."""
        from dac_ros.algos.common.networks import EvalAveragedPolicy

        nets = nets if nets is not None else self.modules()
        parts = [nets[name] for name in self.policy_parts()]
        return parts[0] if len(parts) == 1 else EvalAveragedPolicy(*parts)

    def policy_state(self) -> tuple[str, np.ndarray]:
        """(layout JSON, float32 data) of the policy network only (with its evaluation average, `policy_parts`)."""
        return pack_module(self.policy_module(), self.policy_arch())

    # ---- persistence --------------------------------------------------------------------------
    def modules(self) -> dict[str, nn.Module]:
        """Every network whose parameters are part of the algorithm's state."""
        return {k: v for k, v in vars(self).items() if isinstance(v, nn.Module)}

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {k: v for k, v in vars(self).items() if isinstance(v, torch.optim.Optimizer)}

    optional_extra: frozenset[str] = frozenset()
    """Names in extra_tensors() that a checkpoint from an earlier version may lack (they keep their
    initial value on load); every other name is required."""

    def extra_tensors(self) -> dict[str, torch.Tensor]:
        """Free-standing tensors (e.g. SAC's log temperature) that are state."""
        return {}

    def state_dict(self) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        """The whole algorithm state as (tensors, JSON-able meta): networks, optimisers, free tensors, the
        replay, D_E and the sampling generator. Subclasses with plain-value state extend `meta["algo_state"]`.
        An ensemble's state is one such state per seed (`member_state_dict`)."""
        if self.n_seeds != 1:
            raise RuntimeError(f"an ensemble of seeds {self.seeds} is saved per seed: member_state_dict(e)")
        tensors: dict[str, torch.Tensor] = {}
        meta: dict[str, Any] = {"optimizers": {}}
        for name, m in self.modules().items():
            for k, v in m.state_dict().items():
                tensors[f"module.{name}.{k}"] = v.detach().cpu().contiguous()
        for name, opt in self.optimizers().items():
            t, om = optimizer_to_flat(f"optim.{name}", opt)
            tensors.update(t)
            meta["optimizers"][name] = om
        for name, v in self.extra_tensors().items():
            tensors[f"extra.{name}"] = v.detach().cpu().reshape(-1).clone()
        assert self.replay is not None  # E = 1
        tensors.update(self.replay.state_dict())
        if self.demos is not None:
            for f, v in self.demos._asdict().items():
                tensors[f"demos.{f}"] = v.cpu().contiguous()
        tensors["rng.algo"] = self.generator.get_state()
        return tensors, meta

    def load_state_dict(self, tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> None:
        """Restore what `state_dict` wrote; KeyError/RuntimeError/ValueError when it does not fit."""
        if self.n_seeds != 1:
            raise RuntimeError(f"an ensemble of seeds {self.seeds} is restored per seed: load_member_state_dict")
        for name, m in self.modules().items():
            head = f"module.{name}."
            m.load_state_dict({k[len(head) :]: v for k, v in tensors.items() if k.startswith(head)})
        for name, opt in self.optimizers().items():
            optimizer_from_flat(f"optim.{name}", opt, tensors, meta["optimizers"][name])
        for name, v in self.extra_tensors().items():
            if f"extra.{name}" not in tensors and name in self.optional_extra:
                continue  # state added after the checkpoint was written: keep its initial value
            with torch.no_grad():
                v.copy_(tensors[f"extra.{name}"].reshape(v.shape))
        assert self.replay is not None  # E = 1
        self.replay.load_state_dict(tensors)
        if "demos.obs" in tensors:
            self.demos = Batch(*(tensors[f"demos.{f}"].to(self.device) for f in Batch._fields))
        self.generator.set_state(tensors["rng.algo"])

    # ---- one seed of an ensemble, in the single-seed formats -------------------------------------------
    def _member_maps(self) -> tuple[dict[str, dict[str, Callable]], dict[str, list[Callable]]]:
        """Slice views of every module key and of every optimiser parameter (member_views)."""
        if getattr(self, "_maps", None) is None:
            from dac_ros.algos.common.networks import member_views

            views = {name: member_views(m, self.skeletons[name]) for name, m in self.modules().items()}
            by_param: dict[int, Callable] = {}
            for name, m in self.modules().items():
                for k, p in m.named_parameters():
                    by_param[id(p)] = views[name][k]
            for v in self.extra_tensors().values():
                by_param[id(v)] = lambda t, e: t[e]
            opt_views = {
                name: [by_param[id(p)] for g in opt.param_groups for p in g["params"]]
                for name, opt in self.optimizers().items()
            }
            self._maps = (views, opt_views)
        return self._maps

    def member_module(self, name: str, e: int) -> nn.Module:
        """Network `name` of seed e as a single-seed module (E = 1: the network itself; otherwise the skeleton,
        loaded with seed e's slice: a copy, written back with `put_member_module`)."""
        if self.n_seeds == 1:
            return getattr(self, name)
        views, _ = self._member_maps()
        sk = self.skeletons[name]
        sk.load_state_dict({k: views[name][k](v, e) for k, v in getattr(self, name).state_dict().items()})
        return sk

    def put_member_module(self, name: str, e: int, module: nn.Module) -> None:
        """Write a single-seed module into seed e's slice of network `name` (no-op for E = 1)."""
        if self.n_seeds == 1:
            return
        views, _ = self._member_maps()
        own = getattr(self, name).state_dict()
        with torch.no_grad():
            for k, v in module.state_dict().items():
                views[name][k](own[k], e).copy_(v)

    def member_policy_state(self, e: int) -> tuple[str, np.ndarray]:
        """(layout, data) of seed e's policy, exactly what a single-seed run of seed e would send."""
        if self.n_seeds == 1:
            return self.policy_state()
        views, _ = self._member_maps()
        parts = self.policy_parts()
        if getattr(self, "_policy_layout", None) is None:  # the skeletons' layout and tensor order, once
            self._policy_layout = (
                pack_module(self.policy_module(self.skeletons), self.policy_arch())[0],
                [(name, k) for name in parts for k in self.skeletons[name].state_dict()],
            )
        layout, names = self._policy_layout
        own = {name: getattr(self, name).state_dict() for name in parts}  # seed e's slices straight into the blob
        data = torch.cat([views[n][k](own[n][k], e).detach().to("cpu", torch.float32).reshape(-1) for n, k in names])
        return layout, data.numpy()

    def member_state_dict(self, e: int) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        """Seed e's state in the format of a single-seed run's `state_dict` (its slice of every network,
        optimiser moment and free tensor, its replay, D_E and generator): a single-seed run can load it."""
        if self.n_seeds == 1:
            return self.state_dict()
        views, opt_views = self._member_maps()
        tensors: dict[str, torch.Tensor] = {}
        meta: dict[str, Any] = {"optimizers": {}}
        for name, m in self.modules().items():
            for k, v in m.state_dict().items():
                tensors[f"module.{name}.{k}"] = views[name][k](v, e).detach().cpu().clone().contiguous()
        for name, opt in self.optimizers().items():
            sd = opt.state_dict()
            state = {
                idx: {
                    k: (v if k == "step" or not torch.is_tensor(v) else opt_views[name][idx](v, e))
                    for k, v in st.items()
                }
                for idx, st in sd["state"].items()
            }
            shim = types.SimpleNamespace(
                state_dict=lambda sd=sd, state=state: {"state": state, "param_groups": sd["param_groups"]}
            )
            t, om = optimizer_to_flat(f"optim.{name}", shim)
            tensors.update({k: v.clone() for k, v in t.items()})
            meta["optimizers"][name] = om
        for name, v in self.extra_tensors().items():
            tensors[f"extra.{name}"] = v.detach()[e].cpu().reshape(-1).clone()
        tensors.update(self.replays[e].state_dict())
        demos = self.demo_sets[e]
        if demos is not None:
            for f, v in demos._asdict().items():
                tensors[f"demos.{f}"] = v.cpu().contiguous()
        tensors["rng.algo"] = self.generators[e].get_state()
        return tensors, meta

    def load_member_state_dict(self, e: int, tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> None:
        """Restore seed e from a state in the single-seed format (`member_state_dict`, or a single-seed run's
        `state_dict`); KeyError/ValueError when it does not fit."""
        if self.n_seeds == 1:
            return self.load_state_dict(tensors, meta)
        views, opt_views = self._member_maps()

        def put(dst: torch.Tensor, src: torch.Tensor, what: str) -> None:
            if tuple(dst.shape) != tuple(src.shape):
                raise ValueError(f"{what}: shape {tuple(src.shape)}, this network has {tuple(dst.shape)}")
            dst.copy_(src)

        with torch.no_grad():
            for name, m in self.modules().items():
                for k, v in m.state_dict().items():
                    put(views[name][k](v, e), tensors[f"module.{name}.{k}"], f"module.{name}.{k}")
            for name, opt in self.optimizers().items():
                params = [p for g in opt.param_groups for p in g["params"]]
                head = f"optim.{name}.state."
                for key, v in tensors.items():
                    if not key.startswith(head):
                        continue
                    idx, k = key[len(head) :].split(".", 1)
                    p = params[int(idx)]
                    st = opt.state[p]
                    if k == "step":
                        st["step"] = v.clone().to(p.device if opt.defaults.get("fused") else v.device)
                    else:
                        if k not in st:
                            st[k] = torch.zeros_like(p, memory_format=torch.preserve_format)
                        put(opt_views[name][int(idx)](st[k], e), v.to(p.device), key)
            for name, v in self.extra_tensors().items():
                if f"extra.{name}" not in tensors and name in self.optional_extra:
                    continue
                v[e].copy_(tensors[f"extra.{name}"].reshape(()))
        self.replays[e].load_state_dict(tensors)
        if "demos.obs" in tensors:
            self.demo_sets[e] = Batch(*(tensors[f"demos.{f}"].to(self.device) for f in Batch._fields))
        self.generators[e].set_state(tensors["rng.algo"])

    def check_demonstrations(self, demos: Demonstrations, label: str, unit: str = "transition") -> None:
        """ValueError naming what is wrong with a demonstration set for this task: empty, or other dims."""
        if len(demos) == 0:
            raise ValueError(f"{label} needs at least one demonstration {unit}")
        if demos.obs.shape[1] != self.obs_dim or demos.actions.shape[1] != self.act_dim:
            raise ValueError(
                f"demonstrations have obs/action dims {demos.obs.shape[1]}/{demos.actions.shape[1]}, "
                f"the task has {self.obs_dim}/{self.act_dim}"
            )
