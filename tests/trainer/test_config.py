"""TrainConfig: loading (``base:`` inheritance included), validation and the per-env maps."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from trainer.config import TrainConfig

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def _load(tmp_path: Path, **raw: object) -> TrainConfig:
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(raw))
    return TrainConfig.load(path)


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


BASE = """\
seed: 3
train_maps: ["1", "2", "3"]
env:
  layout: ego-21
  reward: {velocity: 12.5, reach: 10.0}
  physics: {solver_iterations: 20, physics_dt_s: 0.01}
hyperparams: {learning_rate: lin_3e-4, n_steps: 512}
"""


def test_a_config_overrides_one_nested_key_of_its_base(tmp_path: Path) -> None:
    _write(tmp_path / "base.yaml", BASE)
    child = _write(
        tmp_path / "child.yaml",
        "base: base.yaml\nenv: {physics: {solver_iterations: 30}}\nhyperparams: {n_steps: 64}\n",
    )
    config = TrainConfig.load(child)
    assert config.env.physics.solver_iterations == 30
    assert config.env.physics.physics_dt_s == 0.01  # the rest of the mapping stays the base's
    assert config.env.layout == "ego-21" and config.env.reward.reach == 10.0
    assert config.hyperparams == {"learning_rate": "lin_3e-4", "n_steps": 64}
    assert config.seed == 3


def test_lists_and_scalars_replace_the_bases(tmp_path: Path) -> None:
    _write(tmp_path / "base.yaml", BASE)
    child = _write(tmp_path / "child.yaml", 'base: base.yaml\nseed: 4\ntrain_maps: ["2"]\n')
    config = TrainConfig.load(child)
    assert config.train_maps == ("2",) and config.seed == 4


def test_null_replaces_and_replace_tag_replaces_a_whole_mapping(tmp_path: Path) -> None:
    _write(
        tmp_path / "base.yaml",
        BASE + "init_from: m.zip\nstall_reflex: {action: [-1.0, -1.0], after_s: 1.0}\n",
    )
    child = _write(
        tmp_path / "child.yaml",
        "base: base.yaml\nstall_reflex: null\nhyperparams: !replace {n_steps: 40}\n",
    )
    config = TrainConfig.load(child)
    assert config.stall_reflex is None
    assert config.hyperparams == {"n_steps": 40}
    assert TrainConfig.load(tmp_path / "base.yaml").stall_reflex is not None


def test_bases_chain_with_paths_relative_to_the_file_naming_them(tmp_path: Path) -> None:
    _write(tmp_path / "a" / "root.yaml", BASE)
    _write(tmp_path / "b" / "middle.yaml", "base: ../a/root.yaml\nseed: 5\nenv: {map: '2'}\n")
    leaf = _write(tmp_path / "leaf.yaml", "base: b/middle.yaml\nenv: {reward: {fail: 50.0}}\n")
    config = TrainConfig.load(leaf)
    assert config.seed == 5 and config.env.map == "2" and config.env.layout == "ego-21"
    assert config.env.reward.fail == 50.0 and config.env.reward.velocity == 12.5
    assert "base" not in config.to_dict()


def test_a_base_cycle_is_refused(tmp_path: Path) -> None:
    _write(tmp_path / "a.yaml", "base: b.yaml\nseed: 1\n")
    _write(tmp_path / "b.yaml", "base: c.yaml\n")
    _write(tmp_path / "c.yaml", "base: a.yaml\n")
    with pytest.raises(ValueError, match=r"a\.yaml: its base: chain is a cycle"):
        TrainConfig.load(tmp_path / "a.yaml")
    _write(tmp_path / "self.yaml", "base: self.yaml\n")
    with pytest.raises(ValueError, match="cycle"):
        TrainConfig.load(tmp_path / "self.yaml")


def test_a_missing_base_is_refused_naming_the_file(tmp_path: Path) -> None:
    _write(tmp_path / "middle.yaml", "base: nowhere.yaml\n")
    leaf = _write(tmp_path / "leaf.yaml", "base: middle.yaml\n")
    with pytest.raises(ValueError, match=r"config .*middle\.yaml: its base nowhere\.yaml is not"):
        TrainConfig.load(leaf)
    bad = _write(tmp_path / "bad.yaml", "base: [a.yaml]\n")
    with pytest.raises(ValueError, match="base must be a path"):
        TrainConfig.load(bad)


def test_an_unknown_key_is_refused_in_any_file_of_the_chain(tmp_path: Path) -> None:
    _write(tmp_path / "base.yaml", BASE + "train_map: ['1']\n")
    child = _write(tmp_path / "child.yaml", "base: base.yaml\n")
    with pytest.raises(ValueError, match=r"base\.yaml: unknown key\(s\) train_map"):
        TrainConfig.load(child)
    _write(tmp_path / "base.yaml", BASE)
    _write(tmp_path / "child.yaml", "base: base.yaml\nn_env: 2\n")
    with pytest.raises(ValueError, match=r"child\.yaml: unknown key\(s\) n_env"):
        TrainConfig.load(child)
    _write(tmp_path / "child.yaml", "base: base.yaml\nenv: {physics: {solver_iters: 2}}\n")
    with pytest.raises((ValueError, TypeError), match="solver_iters"):
        TrainConfig.load(child)


def test_every_config_loads() -> None:
    paths = sorted(
        p for p in CONFIGS.rglob("*.yaml") if not {"missions", "suites", "sweeps"} & set(p.parts)
    )
    assert len(paths) >= 14
    for path in paths:
        TrainConfig.load(path)


def test_the_shipped_stages_each_fine_tune_the_one_before() -> None:
    stages = sorted((CONFIGS / "shipped").glob("*.yaml"))
    assert [p.name[0] for p in stages] == list("1234567")
    assert TrainConfig.load(stages[0]).init_from is None
    for path in stages[1:]:
        assert TrainConfig.load(path).init_from is not None, path


def test_train_maps_go_round_robin_over_the_envs(tmp_path: Path) -> None:
    config = _load(tmp_path, n_envs=5, train_maps=[1, "random:7"], env={"map": "2"})
    assert [config.env_settings(i).map for i in range(5)] == ["1", "random:7"] * 2 + ["1"]
    # everything but the map stays the env settings'
    assert config.env_settings(1).reward == config.env.reward


def test_map_randomize_replaces_the_envs_ranges_on_its_maps_only(tmp_path: Path) -> None:
    config = _load(
        tmp_path,
        train_maps=[1, "random:7"],
        map_randomize={"random:7": {"wheel_friction": [0.5, 1.25]}},
        env={"randomize": {"wheel_friction": [0.3, 1.25], "mass_scale": [0.9, 1.3]}},
    )
    assert config.env_settings(0).randomize == {
        "mass_scale": (0.9, 1.3),
        "wheel_friction": (0.3, 1.25),
    }
    assert config.env_settings(1).randomize == {
        "mass_scale": (0.9, 1.3),
        "wheel_friction": (0.5, 1.25),
    }
    # It survives the run folder's config.yaml.
    again = _load(tmp_path, **config.to_dict())
    assert again.env_settings(1).randomize == config.env_settings(1).randomize


@pytest.mark.parametrize(
    ("map_randomize", "message"),
    [
        ({"2": {"wheel_friction": [0.5, 1.0]}}, "map_randomize: '2' is not one of train_maps"),
        ({"1": {"wheel_frictin": [0.5, 1.0]}}, "map_randomize.1: .*'wheel_frictin'"),
        ({"1": {"wheel_friction": [1.0, 0.5]}}, "map_randomize.1: .*low <= high"),
        ({"1": [0.5, 1.0]}, "map_randomize must map maps to randomize ranges"),
    ],
)
def test_a_bad_map_randomize_is_refused_naming_it(
    tmp_path: Path, map_randomize: object, message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        _load(tmp_path, train_maps=["1"], map_randomize=map_randomize)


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
    # Nested ones too, by name, as a ValueError (ppmc-train's one-line error), not a TypeError.
    for env, message in (
        ({"reward": {"fial": 1.0}}, "unknown reward weight"),
        ({"physics": {"fial": 1.0}}, "unknown physics setting"),
        ({"recovery": {"fial": 1.0}}, "unknown recovery setting"),
    ):
        with pytest.raises(ValueError, match=f"{message}.*fial"):
            _load(tmp_path, env=env)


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


@pytest.mark.parametrize(
    ("raw", "message"),
    [
        ({"critic_warmup_steps": -1}, "critic_warmup_steps must be >= 0"),
        ({"critic_warmup_steps": 10, "algo": "sac"}, "critic_warmup_steps needs"),
        ({"init_from": "m.onnx", "algo": "td3"}, "ONNX policy needs"),
        ({"stall_reflex": {"after_s": 1.0}}, "stall_reflex needs init_from"),
        ({"desaturate_steps": 100}, "desaturate_steps needs init_from"),
        ({"desaturate_steps": -1, "init_from": "m.zip"}, "desaturate_steps must be >= 0"),
        ({"stall_reflex": {"after": 1.0}, "init_from": "m.zip"}, "stall_reflex: .*unexpected"),
        ({"stall_reflex": {"after_s": 0.1}, "init_from": "m.zip"}, "keep_below_s < after_s"),
        ({"stall_reflex": {"at_steps": -5}}, "at_steps must be >= 0"),
        (
            {
                "stall_reflex": {"at_steps": 500},
                "total_timesteps": 500,
                "env": {"layout": "ego-21"},
            },
            "would never be fitted",
        ),
        (
            {"stall_reflex": {"at_steps": 5}, "env": {"layout": "ego-20"}},
            "layout 'ego-20' has no stall clock",
        ),
    ],
)
def test_bad_warm_start_settings_are_refused(
    tmp_path: Path, raw: dict[str, object], message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        _load(tmp_path, **raw)


def test_a_stall_reflex_later_in_the_run_needs_no_init_from(tmp_path: Path) -> None:
    config = _load(
        tmp_path,
        stall_reflex={"at_steps": 400_000},
        total_timesteps=500_000,
        env={"layout": "ego-21"},
    )
    assert config.stall_reflex is not None and config.stall_reflex.at_steps == 400_000
    assert config.init_from is None


def test_a_bad_low_noise_std_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="low_noise_std must be a positive number"):
        _load(tmp_path, low_noise_from_steps=1000, low_noise_std=-0.1)
    with pytest.raises(ValueError, match="low_noise_from_steps needs algo"):
        _load(tmp_path, algo="td3", low_noise_from_steps=1000)


def test_an_env_section_takes_the_profile_and_the_perturbation_keys(tmp_path: Path) -> None:
    config = _load(
        tmp_path,
        env={"sim_profile": "lunar", "perturb": {"wheel_friction": 0.4, "fix_outage_s": [5, 9]}},
    )
    assert config.env.sim_profile == "lunar"
    assert config.env.perturb == {"fix_outage_s": (5.0, 9.0), "wheel_friction": 0.4}
    assert config.env_settings(0).profile.sensors.map_fix.outages_s == ((5.0, 9.0),)  # type: ignore[union-attr]
    with pytest.raises(ValueError, match="motor_lagg"):
        _load(tmp_path, env={"perturb": {"motor_lagg": 0.1}})
    default = _load(tmp_path, seed=1)
    assert default.env.sim_profile == "field"  # a config that does not say trains on field
    assert TrainConfig.load(CONFIGS / "shipped" / "7_stall_reflex.yaml").env.sim_profile == "paper"
