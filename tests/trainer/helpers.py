"""What the trainer tests share: the ego-20 and ego-21 policies shipped before, and a fresh SB3
policy."""

from __future__ import annotations

from pathlib import Path
from typing import Any

EGO20_MODEL = Path(__file__).resolve().parents[2] / "models" / "clover_ppmc_ego20.onnx"
PAPER_MODEL = EGO20_MODEL.with_name("clover_ppmc_paper.onnx")


def fresh_policy(layout: str, net_arch: tuple[int, ...] = (80,) * 5) -> Any:
    """The SB3 actor-critic policy ``ppmc-train`` would start from, on the flat map."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from trainer.config import TrainConfig
    from trainer.env import CloverPpmcEnv, PpmcSettings
    from trainer.train import new_model

    config = TrainConfig(env=PpmcSettings(map="flat", layout=layout), net_arch=net_arch)
    return new_model(config, DummyVecEnv([lambda: CloverPpmcEnv(config.env)])).policy
