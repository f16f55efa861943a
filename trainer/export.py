"""``ppmc-export``: a trained SB3 policy as an ONNX graph the onboard runtime can fly.

The graph maps contract observations (``protocols.contract.ONNX_INPUT``, [batch, layout size])
straight to motor commands in [-1, 1] (``ONNX_OUTPUT``): the deterministic action, any
observation normalization and the action clipping are inside it, so the runtime only builds the
observation and scales the action to wheel speeds. SB3's own export guide leaves clipping and
normalization to the consumer, which is where mismatches come from (SB3 #1211, rl-zoo #394).
"""

from __future__ import annotations

import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
import yaml

from protocols.contract import ONNX_INPUT, ONNX_OUTPUT, ActionMapping, PolicyContract
from protocols.recovery import RecoverySettings
from trainer.env import PpmcSettings

OPSET = 17


@dataclass(frozen=True)
class TrainedModel:
    """An SB3 model file with the run it came from."""

    model_path: Path
    run_dir: Path | None
    settings: PpmcSettings
    algo: str
    normalizer_path: Path | None


def find_trained_model(path: str | Path) -> TrainedModel:
    """A run folder (its best model, else the final one) or an SB3 zip inside a run folder."""
    path = Path(path)
    if path.is_dir():
        for name in ("best_model.zip", "final_model.zip"):
            if (path / name).is_file():
                model_path = path / name
                break
        else:
            raise ValueError(f"{path} holds no best_model.zip or final_model.zip")
    elif path.suffix == ".zip" and path.is_file():
        model_path = path
    else:
        raise ValueError(f"{path} is neither a run folder nor an SB3 .zip model")
    run_dir = next((p for p in model_path.parents if (p / "config.yaml").is_file()), None)
    if run_dir is None:
        raise ValueError(f"no config.yaml found beside or above {model_path}: which env was it?")
    config = yaml.safe_load((run_dir / "config.yaml").read_text())
    settings = PpmcSettings.from_kwargs(**config["env"])
    stem = model_path.stem
    candidates = {
        "best_model": run_dir / "best_vecnormalize.pkl",
        "final_model": run_dir / "vecnormalize.pkl",
    }
    normalizer = candidates.get(stem)
    if stem.startswith("model_") and stem.endswith("_steps"):  # a checkpoint
        normalizer = model_path.parent / (stem.replace("model_", "model_vecnormalize_", 1) + ".pkl")
    if normalizer is not None and not normalizer.is_file():
        normalizer = None
    return TrainedModel(model_path, run_dir, settings, str(config.get("algo", "ppo")), normalizer)


def load_sb3(trained: TrainedModel) -> Any:
    from trainer.train import _algo_class

    return _algo_class(trained.algo).load(trained.model_path, device="cpu")


class _Deterministic(torch.nn.Module):
    """obs -> (normalize) -> deterministic policy action -> clip to [-1, 1]."""

    def __init__(
        self,
        policy: Any,
        obs_mean: npt.NDArray[Any] | None,
        obs_std: npt.NDArray[Any] | None,
        obs_clip: float,
    ) -> None:
        super().__init__()
        self.policy = policy
        self.normalize = obs_mean is not None
        mean = torch.as_tensor(obs_mean if obs_mean is not None else 0.0, dtype=torch.float32)
        std = torch.as_tensor(obs_std if obs_std is not None else 1.0, dtype=torch.float32)
        self.mean: torch.Tensor
        self.std: torch.Tensor
        self.register_buffer("mean", mean)
        self.register_buffer("std", std)
        self.obs_clip = obs_clip

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if self.normalize:
            obs = torch.clamp((obs - self.mean) / self.std, -self.obs_clip, self.obs_clip)
        action = self.policy._predict(obs, deterministic=True)
        return torch.clamp(action, -1.0, 1.0)


def deterministic_module(trained: TrainedModel) -> torch.nn.Module:
    # Argument checks inside torch.distributions would become constants of a traced graph.
    torch.distributions.Distribution.set_default_validate_args(False)
    model = load_sb3(trained)
    mean = std = None
    clip = 10.0
    if trained.normalizer_path is not None:
        with trained.normalizer_path.open("rb") as fh:
            norm = pickle.load(fh)
        if norm.norm_obs:
            mean = norm.obs_rms.mean
            std = np.sqrt(norm.obs_rms.var + norm.epsilon)
            clip = float(norm.clip_obs)
    module = _Deterministic(model.policy, mean, std, clip)
    module.eval()
    return module


def export_onnx(
    source: str | Path, out: str | Path, recovery: RecoverySettings | None = None
) -> tuple[Path, PolicyContract]:
    """Write the ONNX file for the model at ``source``; returns its path and contract. The
    contract names the stall recovery of the run's env, or ``recovery`` where given (to ship
    a policy trained without one together with one)."""
    import onnx

    trained = find_trained_model(source)
    module = deterministic_module(trained)
    s = trained.settings
    contract = PolicyContract(
        layout_name=s.layout,
        action=ActionMapping(s.physics.max_wheel_speed_rad_s),
        control_period_s=s.physics.control_period_s,
        recovery=recovery or s.recovery,
    )
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    dummy = torch.zeros((1, contract.layout.size), dtype=torch.float32)
    with torch.no_grad():
        torch.onnx.export(
            module,
            (dummy,),
            str(out),
            input_names=[ONNX_INPUT],
            output_names=[ONNX_OUTPUT],
            dynamic_axes={ONNX_INPUT: {0: "batch"}, ONNX_OUTPUT: {0: "batch"}},
            opset_version=OPSET,
            dynamo=False,
        )
    proto = onnx.load(str(out))
    meta = contract.to_metadata()
    run = trained.run_dir
    meta["ppmc.algo"] = trained.algo
    meta["ppmc.training_run"] = str(run.name if run else trained.model_path)
    meta["ppmc.model_file"] = trained.model_path.name
    if run is not None and (run / "git_rev.txt").is_file():
        meta["ppmc.git_rev"] = (run / "git_rev.txt").read_text().strip()
    proto.producer_name = "ppmc-export"
    _set_metadata(proto, meta)
    onnx.save(proto, str(out))
    return out, contract


def rewrite_recovery(
    source: str | Path, out: str | Path, recovery: RecoverySettings, samples: int
) -> tuple[Path, PolicyContract, float]:
    """Copy the exported policy at ``source`` to ``out`` with ``recovery`` named in its contract:
    the graph and every other metadata entry as they were, so a shipped policy's recovery can be
    changed without the SB3 model it came from. The source must load as a policy this build
    flies, and ``out`` must be another file (the source is never overwritten). The copy must act
    as the source does, bit for bit, on ``samples`` random observations before it takes
    ``out``'s name, so ``out`` is written whole and right or not at all. Returns its path, its
    contract and that largest difference (0)."""
    import onnx

    from runtime.policy import Policy

    source, out = Path(source), Path(out)
    before = Policy(source, robot=None)
    if out.resolve() == source.resolve():
        raise ValueError(f"--out {out} is the source model: write the rewritten one elsewhere")
    proto = onnx.load(str(source))
    _set_metadata(
        proto,
        {p.key: p.value for p in proto.metadata_props} | {"ppmc.recovery": recovery.to_json()},
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(out.name + ".partial")
    onnx.save(proto, str(partial))
    try:
        after = Policy(partial, robot=None)
        rng = np.random.default_rng(0)
        obs = rng.uniform(-1, 1, (samples, before.contract.layout.size)).astype(np.float32)
        err = max(float(np.max(np.abs(before.act(o) - after.act(o)))) for o in obs)
        if err != 0.0:
            raise ValueError(f"the copy acts differently from {source} ({err:.2e})")
    except BaseException:
        partial.unlink()
        raise
    partial.replace(out)
    return out, after.contract, err


def _set_metadata(proto: Any, meta: dict[str, str]) -> None:
    """Make ``meta`` the ONNX model's whole metadata, then check the model."""
    import onnx

    del proto.metadata_props[:]
    for key, value in meta.items():
        proto.metadata_props.add(key=key, value=value)
    onnx.checker.check_model(proto)


def parity(
    source: str | Path, onnx_path: str | Path, observations: npt.NDArray[np.float32]
) -> float:
    """max |ONNX - torch| over ``observations`` [n, size], both deterministic and clipped."""
    from runtime.policy import Policy

    module = deterministic_module(find_trained_model(source))
    with torch.no_grad():
        expected = module(torch.as_tensor(observations)).numpy()
    session = Policy(onnx_path)._session
    (got,) = session.run([ONNX_OUTPUT], {ONNX_INPUT: observations.astype(np.float32)})
    return float(np.max(np.abs(got - expected)))


def parity_observations(
    source: str | Path, n_random: int, n_rollout: int, seed: int = 0
) -> npt.NDArray[np.float32]:
    """Uniform random observations in (-1, 1) plus ones from rollouts of the policy itself."""
    from trainer.env import CloverPpmcEnv

    trained = find_trained_model(source)
    rng = np.random.default_rng(seed)
    size = PolicyContract(layout_name=trained.settings.layout).layout.size
    obs = [rng.uniform(-1, 1, (n_random, size)).astype(np.float32)]
    module = deterministic_module(trained)
    env = CloverPpmcEnv(trained.settings)
    o, _ = env.reset(seed=seed)
    rollout: list[npt.NDArray[np.float32]] = []
    with torch.no_grad():
        while len(rollout) < n_rollout:
            rollout.append(o)
            action = module(torch.as_tensor(o[None]))[0].numpy()
            o, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                o, _ = env.reset()
    env.close()
    if rollout:
        obs.append(np.asarray(rollout, dtype=np.float32))
    return np.concatenate(obs)
