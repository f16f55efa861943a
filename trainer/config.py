"""``TrainConfig``: a training run's settings, loaded from a YAML config (``configs/``).

A config may name another one it inherits from: ``base: PATH`` (relative to the file that names
it) and then holds only the keys that differ. Mappings merge key by key, recursively (so
``env: {physics: {solver_iterations: 20}}`` changes one physics setting and keeps the rest);
everything else (lists, scalars, ``null``) replaces what the base has. A mapping tagged
``!replace`` replaces the base's mapping as a whole instead of merging into it (an algorithm's
``hyperparams``, which another algorithm's would not fit). Bases can have bases; a cycle or a
missing base is refused. ``ppmc-train`` writes the resolved config to ``RUN/config.yaml``.
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import yaml

from sim_vehicle.terrain import map_params
from trainer.env import PpmcSettings
from trainer.evaluation.protocol import PAPER_CASES
from trainer.reflex import StallReflex, has_stall_clock

ALGOS = ("ppo", "a2c", "sac", "td3", "acktr")

BASE_KEY = "base"
"""The config key naming the config a config inherits from."""


@dataclass(frozen=True)
class TrainConfig:
    """A training run; every field can be set in the YAML config."""

    algo: str = "ppo"
    seed: int = 1
    total_timesteps: int = 1_000_000
    """0: no training, only the model as initialized (``init_from``, ``stall_reflex``,
    ``desaturate_steps``) saved."""
    n_envs: int = 0  # 0: two envs per CPU core
    rollout_workers: int = 0
    """0: SB3's ``SubprocVecEnv``, one process per env, stepping in lockstep with the policy in
    the main process. N (PPO, A2C, ACKTR): N processes that share the envs and each run whole
    rollouts with a copy of the actor (``trainer.rollouts``), the same algorithm without a
    message per step, for more training throughput (``benchmarks/training_throughput.py``
    measures it)."""
    env: PpmcSettings = field(default_factory=PpmcSettings)
    hyperparams: dict[str, Any] = field(default_factory=dict)
    net_arch: tuple[int, ...] = (80, 80, 80, 80, 80)
    activation: str = "tanh"
    normalize_reward: bool = True
    checkpoint_every_steps: int = 100_000
    eval_every_steps: int = 100_000
    eval_cases: tuple[str, ...] = ("1", "2", "3", "4")
    eval_trials: int = 1
    init_from: str | None = None
    """Fine-tuning: the weights this run starts from, an SB3 zip of the same config (all of the
    model) or an exported ONNX policy (the actor only: see
    :func:`trainer.finetune.init_actor_from_onnx`)."""
    init_action_std: float | None = None
    """Fine-tuning: the Gaussian policy's action std after loading ``init_from`` (PPO, A2C,
    ACKTR; it goes on being learned). A large learned std (about 0.5) hides the stalls the
    deterministic policy drives into: noise of that size breaks them, so training hardly ever
    meets them (docs/experiments/shipped-policy.md)."""
    low_noise_from_steps: int = 0
    """From this many steps on (0: never), the Gaussian policy's action std is ``low_noise_std``
    (set once; it goes on being learned): the low-noise phase that ``init_action_std`` gives a
    fine-tuning run, in the same run (PPO, A2C, ACKTR)."""
    low_noise_std: float = 0.1
    critic_warmup_steps: int = 0
    """Steps at the start during which only the value function learns (PPO, A2C, ACKTR): a
    policy started from ONNX has a fresh critic, whose first advantages are noise that would
    otherwise push a good policy around."""
    stall_reflex: StallReflex | None = None
    """Fit a stall reflex into the weights of a policy whose layout has the stall clock (ego-21,
    ego-36; ``trainer.reflex``; a mapping of :class:`StallReflex` fields in YAML): before
    training, into ``init_from``'s weights, or at ``at_steps`` into the run's own."""
    desaturate_steps: int = 0
    """Fine-tuning: fit the actor for this many steps (on states its deterministic policy visits)
    so that its means lie inside the action bounds, acting as before; done after
    ``stall_reflex``. RL's noise cannot move an action whose mean lies far beyond the clip
    (``trainer.saturation``)."""
    train_maps: tuple[str, ...] = ()
    """Maps the training envs run on, env i on ``train_maps[i % len]`` (domain randomization over
    terrain); empty: every env on ``env.map``. One map per env because building a heightfield
    costs about a second, too much for every episode."""
    map_randomize: dict[str, dict[str, tuple[float, float]]] = field(default_factory=dict)
    """Per train map, ``env.randomize`` ranges that replace the env's for that map's envs (the
    other keys stay the env's): e.g. low friction only on ground it can climb, since a wheel
    at friction mu climbs a slope of at most mu."""
    eval_maps: tuple[str, ...] = ()
    """Maps of the periodic evaluation (model selection); empty: ``env.map``. Keep the test
    maps out of it, or the best model is chosen on the test set."""

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {', '.join(ALGOS)}, got {self.algo!r}")
        for name in ("critic_warmup_steps", "desaturate_steps", "low_noise_from_steps"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.total_timesteps < 0:
            raise ValueError(f"total_timesteps must be >= 0, got {self.total_timesteps}")
        for name in ("checkpoint_every_steps", "eval_every_steps"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.n_envs < 0:
            raise ValueError(f"n_envs must be >= 0, got {self.n_envs}")
        if not 0 <= self.rollout_workers <= self.num_envs:
            raise ValueError(
                f"rollout_workers must be in 0..{self.num_envs} (the envs), "
                f"got {self.rollout_workers}"
            )
        if self.rollout_workers and self.algo not in ("ppo", "a2c", "acktr"):
            raise ValueError("rollout_workers needs an on-policy algo: ppo, a2c or acktr")
        if self.activation not in ("tanh", "relu"):
            raise ValueError(f"activation must be tanh or relu, got {self.activation!r}")
        unknown = [c for c in self.eval_cases if c not in PAPER_CASES]
        if unknown:
            raise ValueError(f"unknown eval case(s) {unknown}; known: {sorted(PAPER_CASES)}")
        for name in (*self.train_maps, *self.eval_maps):
            map_params(name)  # raises for an unknown map
        checked = {}
        for name, ranges in self.map_randomize.items():
            if name not in self.train_maps:
                raise ValueError(f"map_randomize: {name!r} is not one of train_maps")
            try:  # the env's own check, on the ranges this map's envs get
                drawn = self.env_settings(self.train_maps.index(name)).randomize
            except ValueError as exc:
                raise ValueError(f"map_randomize.{name}: {exc}") from None
            checked[name] = {key: drawn[key] for key in ranges}
        object.__setattr__(self, "map_randomize", checked)
        for name in ("init_action_std", "low_noise_std"):
            std = getattr(self, name)
            if std is not None and not (
                isinstance(std, int | float) and math.isfinite(std) and std > 0
            ):
                raise ValueError(f"{name} must be a positive number, got {std!r}")
        std = self.init_action_std
        reflex_at = self.stall_reflex.at_steps if self.stall_reflex is not None else 0
        reflex_later = reflex_at > 0
        # Settings of the Gaussian actor-critic policies only; (name, in use, needs init_from).
        onnx_init = self.init_from is not None and self.init_from.endswith(".onnx")
        for name, used, needs_init in (
            ("init_action_std", std is not None, True),
            ("stall_reflex", self.stall_reflex is not None, not reflex_later),
            ("desaturate_steps", self.desaturate_steps > 0, True),
            ("critic_warmup_steps", self.critic_warmup_steps > 0, False),
            ("low_noise_from_steps", self.low_noise_from_steps > 0, False),
            ("init_from an ONNX policy", onnx_init, False),
        ):
            no_init = needs_init and self.init_from is None
            if used and (no_init or self.algo not in ("ppo", "a2c", "acktr")):
                needs = "init_from and " if needs_init else ""
                raise ValueError(f"{name} needs {needs}algo ppo, a2c or acktr")
        if self.stall_reflex is not None and not has_stall_clock(self.env.layout):
            raise ValueError(f"stall_reflex: layout {self.env.layout!r} has no stall clock")
        if reflex_later and reflex_at >= self.total_timesteps:
            raise ValueError(
                f"stall_reflex at_steps {reflex_at} is not before total_timesteps "
                f"{self.total_timesteps}: the reflex would never be fitted"
            )

    @property
    def num_envs(self) -> int:
        return self.n_envs or 2 * (os.cpu_count() or 1)

    @classmethod
    def load(cls, path: str | Path) -> TrainConfig:
        """The config in YAML file ``path``, its ``base:`` chain resolved (module docstring)."""
        raw = resolve(path)
        raw["env"] = PpmcSettings.from_kwargs(**(raw.get("env") or {}))
        if isinstance(raw.get("stall_reflex"), dict):
            reflex = raw["stall_reflex"]
            if "action" in reflex:
                reflex["action"] = tuple(float(a) for a in reflex["action"])
            try:
                raw["stall_reflex"] = StallReflex(**reflex)
            except TypeError as exc:
                raise ValueError(f"config {path}: stall_reflex: {exc}") from None
        for key in ("net_arch", "eval_cases", "train_maps", "eval_maps"):
            if key in raw:
                raw[key] = tuple(int(v) if key == "net_arch" else str(v) for v in raw[key])
        if "map_randomize" in raw:
            if not isinstance(raw["map_randomize"], dict) or not all(
                isinstance(r, dict) for r in raw["map_randomize"].values()
            ):
                raise ValueError(f"config {path}: map_randomize must map maps to randomize ranges")
            raw["map_randomize"] = {str(m): r for m, r in raw["map_randomize"].items()}
        try:
            return cls(**raw)
        except TypeError as exc:
            raise ValueError(f"config {path}: {exc}") from None

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["env"] = self.env.to_dict()
        if self.stall_reflex is not None:
            d["stall_reflex"]["action"] = list(self.stall_reflex.action)
        d["net_arch"] = list(self.net_arch)
        for key in ("eval_cases", "train_maps", "eval_maps"):
            d[key] = list(getattr(self, key))
        d["map_randomize"] = {
            m: {k: list(v) for k, v in ranges.items()} for m, ranges in self.map_randomize.items()
        }
        return d

    def env_settings(self, rank: int) -> PpmcSettings:
        """The settings of training env ``rank``."""
        if not self.train_maps:
            return self.env
        name = self.train_maps[rank % len(self.train_maps)]
        ranges = self.map_randomize.get(name, {})
        return replace(self.env, map=name, randomize={**self.env.randomize, **ranges})


class _Replace(dict[str, Any]):
    """A mapping tagged ``!replace``: it replaces the base's mapping instead of merging."""


class _Loader(yaml.SafeLoader):
    """YAML's safe loader plus the ``!replace`` tag."""


def _construct_replace(loader: _Loader, node: yaml.Node) -> _Replace:
    if not isinstance(node, yaml.MappingNode):
        raise yaml.constructor.ConstructorError(
            None, None, "!replace tags a mapping", node.start_mark
        )
    mapping: dict[str, Any] = loader.construct_mapping(node, deep=True)  # type: ignore[assignment]
    return _Replace(mapping)


_Loader.add_constructor("!replace", _construct_replace)


def _merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """``override`` over ``base``: mappings merge recursively, anything else replaces."""
    merged = dict(base)
    for key, value in override.items():
        old = merged.get(key)
        if isinstance(value, dict) and not isinstance(value, _Replace) and isinstance(old, dict):
            merged[key] = _merge(old, value)
        else:
            merged[key] = value
    return merged


def _plain(value: Any) -> Any:
    """``value`` with every ``!replace`` mapping turned into a plain dict."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_plain(v) for v in value]
    return value


def _read(path: Path, chain: tuple[Path, ...]) -> dict[str, Any]:
    """The settings of ``path`` merged over those of its ``base:`` chain; ``chain``: the files
    that named it, each as base of the one before."""
    if path.resolve() in chain:
        loop = " -> ".join(str(p) for p in (*chain, path.resolve()))
        raise ValueError(f"config {path}: its base: chain is a cycle ({loop})")
    try:
        raw = yaml.load(path.read_text(), Loader=_Loader) or {}  # a SafeLoader, plus !replace
    except (OSError, yaml.YAMLError) as exc:
        raise ValueError(f"cannot read config {path}: {exc}") from None
    if not isinstance(raw, dict):
        raise ValueError(f"config {path} must be a mapping of settings")
    unknown = set(raw) - {f.name for f in fields(TrainConfig)} - {BASE_KEY}
    if unknown:
        raise ValueError(f"config {path}: unknown key(s) {', '.join(sorted(unknown))}")
    base = raw.pop(BASE_KEY, None)
    if base is None:
        return raw
    if not isinstance(base, str):
        raise ValueError(f"config {path}: base must be a path to a config, got {base!r}")
    base_path = path.parent / base
    if not base_path.is_file():
        raise ValueError(f"config {path}: its base {base} is not a file ({base_path})")
    return _merge(_read(base_path, (*chain, path.resolve())), raw)


def resolve(path: str | Path) -> dict[str, Any]:
    """The raw settings of config ``path`` with its ``base:`` chain merged in (no ``base`` key
    left): what :meth:`TrainConfig.load` builds the config from."""
    resolved: dict[str, Any] = _plain(_read(Path(path), ()))
    return resolved
