"""TrainConfig: loading, validation and the per-env maps."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from trainer.train import TrainConfig


def _load(tmp_path: Path, **raw: object) -> TrainConfig:
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(raw))
    return TrainConfig.load(path)


def test_train_maps_go_round_robin_over_the_envs(tmp_path: Path) -> None:
    config = _load(tmp_path, n_envs=5, train_maps=[1, "random:7"], env={"map": "2"})
    assert [config.env_settings(i).map for i in range(5)] == ["1", "random:7"] * 2 + ["1"]
    # everything but the map stays the env settings'
    assert config.env_settings(1).reward == config.env.reward


def test_no_train_maps_means_every_env_on_the_env_map(tmp_path: Path) -> None:
    config = _load(tmp_path, env={"map": "3"})
    assert {config.env_settings(i).map for i in range(4)} == {"3"}
    assert config.eval_maps == ()


@pytest.mark.parametrize("key", ["train_maps", "eval_maps"])
def test_an_unknown_map_is_refused_when_loading(tmp_path: Path, key: str) -> None:
    with pytest.raises(ValueError, match="unknown map 'moon'"):
        _load(tmp_path, **{key: ["1", "moon"]})


def test_unknown_keys_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown key"):
        _load(tmp_path, train_map=["1"])


def test_the_shipped_configs_load() -> None:
    paths = sorted((Path(__file__).resolve().parents[2] / "configs").glob("clover_*.yaml"))
    assert paths
    for path in paths:
        TrainConfig.load(path)


@pytest.mark.parametrize(
    "raw",
    [
        {"init_action_std": 0.1},  # nothing to fine-tune
        {"init_action_std": 0.1, "init_from": "x.zip", "algo": "sac"},  # no Gaussian std
        {"init_action_std": 0.0, "init_from": "x.zip"},
        {"init_action_std": float("nan"), "init_from": "x.zip"},
    ],
)
def test_a_bad_init_action_std_is_refused(tmp_path: Path, raw: dict[str, object]) -> None:
    with pytest.raises(ValueError, match="init_action_std"):
        _load(tmp_path, **raw)
