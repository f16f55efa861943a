"""train -> export -> evaluate through the real CLIs on a tiny budget, ONNX parity, the schema."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest
import yaml

from tests.trainer.helpers import EGO20_MODEL
from trainer.export import parity, parity_observations

pytestmark = pytest.mark.slow

BIN = Path(sys.executable).parent
TINY = {
    "algo": "ppo",
    "seed": 3,
    "total_timesteps": 1024,
    "n_envs": 2,
    "rollout_workers": 2,  # the recommended way (trainer.rollouts), through the real CLIs
    "checkpoint_every_steps": 512,
    "eval_every_steps": 1024,
    "eval_cases": ["4"],
    "train_maps": ["1", "flat"],
    "eval_maps": ["flat"],
    "env": {"map": "1", "physics": {"solver_iterations": 20}},
    "hyperparams": {"n_steps": 256, "batch_size": 128, "n_epochs": 2},
}


def run(*args: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(BIN / args[0]), *args[1:]], capture_output=True, text=True, timeout=timeout
    )


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("pipeline")
    config = root / "tiny.yaml"
    config.write_text(yaml.safe_dump(TINY))
    out = root / "run"
    done = run("ppmc-train", "--config", str(config), "--out", str(out), "--no-progress")
    assert done.returncode == 0, done.stderr
    return out


def test_train_writes_a_complete_run_folder(tiny_run: Path) -> None:
    for name in (
        "config.yaml",
        "git_rev.txt",
        "final_model.zip",
        "best_model.zip",
        "evaluations.jsonl",
        "checkpoints/model_512_steps.zip",
        "checkpoints.jsonl",
    ):
        assert (tiny_run / name).is_file(), name
    resolved = yaml.safe_load((tiny_run / "config.yaml").read_text())
    assert resolved["env"]["reward"]["velocity"] == 12.5  # defaults filled in
    assert resolved["net_arch"] == [80] * 5
    assert resolved["train_maps"] == ["1", "flat"] and resolved["eval_maps"] == ["flat"]
    evals = [json.loads(line) for line in (tiny_run / "evaluations.jsonl").read_text().splitlines()]
    assert evals and {"steps", "wall_s", "success_rate"} <= set(evals[0])
    lines = (tiny_run / "checkpoints.jsonl").read_text().splitlines()
    times = [(t["steps"], t["wall_s"]) for t in map(json.loads, lines)]
    assert [t[0] for t in times] == [512, 1024] and 0 < times[0][1] < times[1][1]


def test_resume_continues_from_the_last_checkpoint(tiny_run: Path, tmp_path: Path) -> None:
    config = tmp_path / "more.yaml"
    config.write_text(yaml.safe_dump({**TINY, "total_timesteps": 2048}))
    # The run's record says its best model cannot be beaten: the resumed run must keep it.
    log = tiny_run / "evaluations.jsonl"
    best = {
        "steps": 1024,
        "wall_s": 1000.0,
        "success_rate": 1.0,
        "mean_time_s": 0.0,
        "failures": [],
    }
    log.write_text(json.dumps(best) + "\n")
    kept = (tiny_run / "best_model.zip").read_bytes()
    done = run(
        "ppmc-train", "--config", str(config), "--out", str(tiny_run), "--resume", "--no-progress"
    )
    assert done.returncode == 0, done.stderr
    assert "resuming from model_1024_steps.zip" in done.stdout
    assert (tiny_run / "checkpoints" / "model_2048_steps.zip").is_file()
    evals = [json.loads(line) for line in log.read_text().splitlines()]
    assert [e["steps"] for e in evals] == [1024, 2048]  # 1024 is not evaluated again
    assert evals[1]["wall_s"] > 1000.0  # the clock goes on from the run's last record
    assert (tiny_run / "best_model.zip").read_bytes() == kept


def test_fine_tuning_runs_with_the_action_std_it_is_given(tiny_run: Path, tmp_path: Path) -> None:
    import torch
    from stable_baselines3 import PPO

    start = PPO.load(tiny_run / "final_model.zip", device="cpu")
    assert float(torch.exp(start.policy.log_std).mean()) > 0.5  # SB3's initial std is 1
    config = tmp_path / "finetune.yaml"
    tuned = {
        **TINY,
        "total_timesteps": 512,
        "init_from": str(tiny_run / "final_model.zip"),
        "init_action_std": 0.1,
    }
    config.write_text(yaml.safe_dump(tuned))
    out = tmp_path / "tuned"
    done = run("ppmc-train", "--config", str(config), "--out", str(out), "--no-progress")
    assert done.returncode == 0, done.stderr
    std = torch.exp(PPO.load(out / "final_model.zip", device="cpu").policy.log_std)
    # one update of a few small Adam steps moves it little from the 0.1 it started at
    assert torch.allclose(std, torch.full_like(std, 0.1), rtol=0.05)


def test_fine_tuning_from_onnx_trains_the_critic_first(tmp_path: Path) -> None:
    """The shipped ego-20 actor starts an ego-21 run; during the critic warm-up only the value
    function moves."""
    import torch
    from stable_baselines3 import PPO

    onnx_model = EGO20_MODEL
    tuned = {
        **TINY,
        "total_timesteps": 512,
        "init_from": str(onnx_model),
        "critic_warmup_steps": 1024,
        "env": {**TINY["env"], "layout": "ego-21"},
    }
    config = tmp_path / "from_onnx.yaml"
    config.write_text(yaml.safe_dump(tuned))
    out = tmp_path / "from_onnx"
    done = run("ppmc-train", "--config", str(config), "--out", str(out), "--no-progress")
    assert done.returncode == 0, done.stderr
    trained = PPO.load(out / "final_model.zip", device="cpu").policy.state_dict()
    started = PPO.load(out / "checkpoints" / "model_512_steps.zip", device="cpu")
    graph = onnx.load(str(onnx_model)).graph
    weights = {i.name: onnx.numpy_helper.to_array(i) for i in graph.initializer}
    first = trained["mlp_extractor.policy_net.0.weight"].numpy()
    assert np.array_equal(first[:, :20], weights["policy.mlp_extractor.policy_net.0.weight"])
    assert not first[:, 20].any()
    assert np.array_equal(trained["action_net.weight"].numpy(), weights["policy.action_net.weight"])
    # The checkpoint at 512 steps is taken before the run's one update: the critic moved.
    before = started.policy.state_dict()
    assert not torch.equal(trained["value_net.weight"], before["value_net.weight"])
    assert torch.equal(trained["log_std"], before["log_std"])


def test_a_run_of_zero_steps_saves_the_policy_with_its_fitted_reflex(tmp_path: Path) -> None:
    """total_timesteps 0: the ego-20 actor, widened to ego-21 and given a reverse reflex, is
    saved as it is; exported, it drives as before until stalled and backs up after 1 s."""
    from runtime.policy import Policy
    from trainer.env import PpmcSettings
    from trainer.reflex import visited_observations

    onnx_model = EGO20_MODEL
    reflex = {"action": [-1.0, -1.0], "after_s": 1.0, "keep_below_s": 0.3, "steps": 1000}
    config = tmp_path / "reflex.yaml"
    raw = {**TINY, "total_timesteps": 0, "init_from": str(onnx_model), "stall_reflex": reflex}
    raw["env"] = {**TINY["env"], "layout": "ego-21"}
    config.write_text(yaml.safe_dump(raw))
    out = tmp_path / "reflex"
    done = run("ppmc-train", "--config", str(config), "--out", str(out), "--no-progress")
    assert done.returncode == 0, done.stderr
    assert "stall reflex fitted" in done.stdout
    assert not (out / "checkpoints").exists() or not any((out / "checkpoints").iterdir())
    exported = tmp_path / "reflex.onnx"
    done = run("ppmc-export", str(out), "--out", str(exported), "--parity-samples", "200")
    assert done.returncode == 0, done.stderr
    from stable_baselines3 import PPO

    policy = PPO.load(out / "final_model.zip", device="cpu").policy
    obs = visited_observations(policy, PpmcSettings.from_kwargs(**raw["env"]), 200)
    obs[:, 20] = 0.0
    new, old = Policy(exported), Policy(onnx_model)
    for o in obs[:50]:
        assert np.allclose(new.act(o), old.act(o[:20]), atol=1e-5)  # not stalled: as before
    stalled = obs.copy()
    stalled[:, 20] = 0.5  # 1 s
    backing = np.array([new.act(o) for o in stalled])
    assert np.abs(backing + 1.0).mean() < 0.1


def test_a_desaturated_start_keeps_the_actions_with_its_means_inside_the_bounds(
    tmp_path: Path,
) -> None:
    import torch

    from runtime.policy import Policy
    from trainer.env import PpmcSettings
    from trainer.reflex import visited_observations

    raw = {**TINY, "total_timesteps": 0, "init_from": str(EGO20_MODEL), "desaturate_steps": 300}
    raw["env"] = {**TINY["env"], "layout": "ego-20"}
    config = tmp_path / "desaturate.yaml"
    config.write_text(yaml.safe_dump(raw))
    out = tmp_path / "desaturate"
    done = run("ppmc-train", "--config", str(config), "--out", str(out), "--no-progress")
    assert done.returncode == 0, done.stderr
    fit = dict(re.findall(r"(\w+) ([\d.e-]+)", done.stdout.split("actor desaturated:")[1]))
    assert float(fit["saturated_before"]) > 0.3 and float(fit["saturated_after"]) < 0.05

    from stable_baselines3 import PPO

    policy = PPO.load(out / "final_model.zip", device="cpu").policy
    obs = visited_observations(policy, PpmcSettings.from_kwargs(**raw["env"]), 300, seed=5)
    with torch.no_grad():
        means = policy._predict(torch.as_tensor(obs), deterministic=True).numpy()
    old = np.array([Policy(EGO20_MODEL).act(o) for o in obs])
    assert (np.abs(means) > 1.1).mean() < 0.1
    assert np.abs(np.clip(means, -1, 1) - old).mean() < 0.1


def test_training_logs_how_its_episodes_end_and_where_its_time_goes(tmp_path: Path) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from trainer.callbacks import OUTCOMES

    short = {**TINY, "total_timesteps": 512, "hyperparams": {"n_steps": 128, "batch_size": 64}}
    short["env"] = {**TINY["env"], "time_limit_s": 2.0}  # episodes of 20 steps
    config = tmp_path / "short.yaml"
    config.write_text(yaml.safe_dump(short))
    out = tmp_path / "short"
    done = run("ppmc-train", "--config", str(config), "--out", str(out), "--no-progress")
    assert done.returncode == 0, done.stderr
    (events,) = (out / "tb").glob("*/events*")
    logged = EventAccumulator(str(events))
    logged.Reload()
    shares = {name: logged.Scalars(f"rollout/outcome_{name}")[-1].value for name in OUTCOMES}
    assert sum(shares.values()) == pytest.approx(1.0)
    assert shares["timeout"] > 0.5  # 2 s is seldom enough to reach two random waypoints
    # two rollouts of 256 steps: both timed, and the update between them
    assert [e.step for e in logged.Scalars("time/rollout_s")] == [256, 512]
    assert all(e.value > 0 for e in logged.Scalars("time/rollout_s"))
    (update,) = logged.Scalars("time/update_s")
    assert update.step == 512 and update.value > 0


def test_export_then_evaluate_the_onnx(tiny_run: Path, tmp_path: Path) -> None:
    onnx_path = tmp_path / "tiny.onnx"
    done = run("ppmc-export", str(tiny_run), "--out", str(onnx_path), "--parity-samples", "500")
    assert done.returncode == 0, done.stderr
    model = onnx.load(str(onnx_path))
    onnx.checker.check_model(model)
    assert model.opset_import[0].version >= 17
    meta = {p.key: p.value for p in model.metadata_props}
    assert meta["ppmc.layout"] == "ego-20" and meta["ppmc.control_period_s"] == "0.1"
    assert meta["ppmc.training_run"] == tiny_run.name and meta["ppmc.robot"] == "CLOVER"

    cases = tmp_path / "cases.json"
    cases.write_text(json.dumps({"short": [[1.0, 0.5], [0.0, 1.5]]}))
    out = tmp_path / "eval"
    done = run(
        "ppmc-eval",
        str(onnx_path),
        "--maps",
        "2",
        "random:1",
        "--trials",
        "2",
        "--cases",
        str(cases),
        "--out",
        str(out),
        "--no-progress",
        "--sim-profile",
        "lunar",
        "--perturb",
        "wheel_friction=0.7",
        "com_offset_m=0.01,0",
    )
    assert done.returncode == 0, done.stderr
    doc = json.loads((out / "results.json").read_text())
    profile = doc["protocol"]["profile"]  # the world it ran in, every setting of it
    assert profile["name"] == "lunar" and profile["gravity_m_s2"] == 1.62
    assert profile["perturbations"] == {"com_offset_m": [0.01, 0.0], "wheel_friction": 0.7}
    assert profile["sensors"]["map_fix"]["rate_hz"] == 1 / 30
    assert doc["protocol"]["env"]["sim_profile"] == "lunar"
    bad = run("ppmc-eval", str(onnx_path), "--out", str(out), "--perturb", "mass=2")
    assert bad.returncode == 2 and "perturbation 'mass' is unknown" in bad.stderr
    assert [(r["case"], r["map"]) for r in doc["rows"]] == [("short", "2"), ("short", "random:1")]
    for row in doc["rows"]:
        assert {"case", "map", "trials", "successes", "spl", "mean_time_s"} <= set(row)
        assert row["trials"] == 2 and 0 <= row["successes"] <= 2 and 0 <= row["spl"] <= 1
    assert doc["protocol"]["trials_per_case_and_map"] == 2
    assert doc["protocol"]["env"]["physics"]["solver_iterations"] == 100  # paper physics
    assert doc["protocol"]["env"]["stuck_time_s"] == 2.0  # the runtime's failsafe
    for fig in (
        "fig5_all_trials_map2.png",
        "fig6_paths_per_case_and_map.png",
        "fig3_3d_caseshort.png",
    ):
        assert (out / fig).stat().st_size > 10_000
    assert "| short | (1,0.5) -> (0,1.5) |" in (out / "table.md").read_text()


def test_a_policy_ships_with_a_stall_recovery_and_is_evaluated_with_or_without_it(
    tiny_run: Path, tmp_path: Path
) -> None:
    from protocols.recovery import RecoverySettings

    onnx_path = tmp_path / "recovering.onnx"
    args = ("--out", str(onnx_path), "--recovery", "--parity-samples", "200")
    done = run("ppmc-export", str(tiny_run), *args)
    assert done.returncode == 0 and "stall recovery" in done.stdout, done.stderr
    meta = {p.key: p.value for p in onnx.load(str(onnx_path)).metadata_props}
    assert RecoverySettings.from_json(meta["ppmc.recovery"]) == RecoverySettings()
    # one named by its fields; a bad one refused, the file already written left as it was
    watched = tmp_path / "watched.onnx"
    args = (
        "--out",
        str(watched),
        "--recovery",
        '{"progress_window_s": 20}',
        "--parity-samples",
        "200",
    )
    assert run("ppmc-export", str(tiny_run), *args).returncode == 0
    meta = {p.key: p.value for p in onnx.load(str(watched)).metadata_props}
    assert RecoverySettings.from_json(meta["ppmc.recovery"]).progress_window_s == 20.0
    before = watched.read_bytes()
    args = ("--out", str(watched), "--recovery", '{"progress_window_s": -1}')
    done = run("ppmc-export", str(tiny_run), *args)
    assert done.returncode != 0 and "progress_window_s must be >= 0" in done.stderr
    assert watched.read_bytes() == before

    cases = tmp_path / "cases.json"
    cases.write_text(json.dumps({"short": [[1.0, 0.5]]}))
    for flags, recovery in (((), RecoverySettings().to_dict()), (("--no-recovery",), None)):
        out = tmp_path / f"eval{len(flags)}"
        done = run(
            "ppmc-eval", str(onnx_path), "--maps", "flat", "--trials", "1", "--cases", str(cases),
            "--out", str(out), "--no-progress", *flags,
        )  # fmt: skip
        assert done.returncode == 0, done.stderr
        doc = json.loads((out / "results.json").read_text())
        assert doc["protocol"]["env"]["recovery"] == recovery
        assert ("with its stall recovery" in doc["protocol"]["policy"]) == (recovery is not None)
        assert doc["total"]["recoveries"] == sum(t["recoveries"] for t in doc["trials"])
        assert doc["rows"][0]["recoveries"] == doc["total"]["recoveries"]


def test_an_exported_policy_gets_another_recovery_and_nothing_else_changes(
    tmp_path: Path,
) -> None:
    """``ppmc-export MODEL.onnx --recovery JSON``: the shipped model with a recovery it was not
    exported with; the graph, the other metadata and the actions unchanged; the source and an
    existing output never overwritten by a refused call."""
    from protocols.recovery import RecoverySettings
    from runtime.policy import Policy

    shipped = Path(__file__).parents[2] / "models" / "clover_ppmc.onnx"
    source = tmp_path / "shipped.onnx"
    source.write_bytes(shipped.read_bytes())
    out = tmp_path / "faster.onnx"
    done = run(
        "ppmc-export", str(source), "--recovery", '{"stuck_trigger_s": 0.5}', "--out", str(out),
        "--parity-samples", "300",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "max |new - old| over 300 observations: 0.00e+00" in done.stdout
    old, new = onnx.load(str(source)), onnx.load(str(out))
    assert new.graph == old.graph
    meta_old = {p.key: p.value for p in old.metadata_props}
    meta_new = {p.key: p.value for p in new.metadata_props}
    assert meta_new.pop("ppmc.recovery") != meta_old.pop("ppmc.recovery")
    assert meta_new == meta_old
    assert Policy(out).contract.recovery == RecoverySettings(stuck_trigger_s=0.5)
    assert source.read_bytes() == shipped.read_bytes()

    written = out.read_bytes()
    for args, message in (
        (("--recovery", "--out", str(source)), "is the source model"),
        (("--out", str(out)), "give --recovery [JSON] and --out"),
        (("--recovery",), "give --recovery [JSON] and --out"),
        (("--recovery", '{"trigger_s": 0}', "--out", str(out)), "trigger_s must be > 0"),
    ):
        done = run("ppmc-export", str(source), *args)
        assert done.returncode == 2 and message in done.stderr, done.stderr
    assert source.read_bytes() == shipped.read_bytes() and out.read_bytes() == written
    done = run("ppmc-export", str(tmp_path / "missing.onnx"), "--recovery", "--out", str(out))
    assert done.returncode == 2 and "does not exist" in done.stderr
    assert not list(tmp_path.glob("*.partial"))


def test_onnx_matches_torch_over_10k_observations(tiny_run: Path, tmp_path: Path) -> None:
    from trainer.export import export_onnx

    onnx_path, _ = export_onnx(tiny_run, tmp_path / "p.onnx")
    obs = parity_observations(tiny_run, 5_000, 5_000, seed=1)
    assert obs.shape[0] == 10_000
    assert np.abs(obs).max() < 1.0
    assert parity(tiny_run, onnx_path, obs) <= 1e-5


def test_scripted_follower_has_a_known_outcome(tmp_path: Path) -> None:
    out = tmp_path / "scripted"
    done = run(
        "ppmc-eval",
        "scripted",
        "--maps",
        "2",
        "--trials",
        "3",
        "--out",
        str(out),
        "--cases",
        str(_write(tmp_path / "c.json", {"4": [[0, 8], [3, 10]]})),
        "--stuck-time",
        "0",
        "--no-progress",
    )
    assert done.returncode == 0, done.stderr
    doc = json.loads((out / "results.json").read_text())
    assert doc["protocol"]["env"]["stuck_time_s"] == 0.0
    (row,) = doc["rows"]
    assert row["successes"] == 3
    assert row["spl"] > 0.85  # near-straight lines after turning on the spot (0.92 measured)
    assert 60 < row["mean_time_s"] < 100  # 11.6 m at up to 0.2 m/s plus turning on the spot


def test_acktr_trains_resumes_exports_and_evaluates_like_ppo(tmp_path: Path) -> None:
    """``algo: acktr`` through the same CLIs: the paper's learner is a first-class algorithm."""
    tiny = {
        **TINY,
        "algo": "acktr",
        "total_timesteps": 480,  # 6 updates of 2 envs x 40 steps (Table I's batch per env)
        "checkpoint_every_steps": 240,
        "eval_every_steps": 480,
        "hyperparams": {"n_steps": 40},
    }
    out = tmp_path / "run"
    config = _write(tmp_path / "acktr.yaml", tiny)
    done = run("ppmc-train", "--config", str(config), "--out", str(out), "--no-progress")
    assert done.returncode == 0, done.stderr
    more = _write(tmp_path / "more.yaml", {**tiny, "total_timesteps": 720})
    done = run("ppmc-train", "--config", str(more), "--out", str(out), "--resume", "--no-progress")
    assert done.returncode == 0, done.stderr
    assert "resuming from model_480_steps.zip" in done.stdout
    assert (out / "checkpoints" / "model_720_steps.zip").is_file()

    onnx_path = tmp_path / "acktr.onnx"
    done = run("ppmc-export", str(out), "--out", str(onnx_path), "--parity-samples", "500")
    assert done.returncode == 0, done.stderr
    meta = {p.key: p.value for p in onnx.load(str(onnx_path)).metadata_props}
    assert meta["ppmc.algo"] == "acktr"

    cases = _write(tmp_path / "cases.json", {"short": [[1.0, 0.5], [0.0, 1.5]]})
    for model, policy in ((out, "SB3 acktr"), (onnx_path, "ONNX")):  # torch, onnxruntime
        done = run(
            "ppmc-eval", str(model), "--maps", "flat", "--trials", "1", "--cases", str(cases),
            "--out", str(tmp_path / "eval"), "--no-progress",
        )  # fmt: skip
        assert done.returncode == 0, done.stderr
        doc = json.loads((tmp_path / "eval" / "results.json").read_text())
        assert doc["protocol"]["policy"].startswith(policy) and doc["total"]["trials"] == 1


def test_an_interrupted_evaluation_resumes_from_its_journal(tmp_path: Path) -> None:
    cases = _write(tmp_path / "c.json", {"short": [[1.0, 0.5], [0.0, 1.5]]})
    args = ("ppmc-eval", "scripted", "--maps", "flat", "--cases", str(cases), "--no-progress")
    full, part = tmp_path / "full", tmp_path / "part"
    assert run(*args, "--trials", "3", "--out", str(full)).returncode == 0
    header, *lines = (full / "trials.jsonl").read_text().splitlines()
    assert len(lines) == 3
    # The journal is in the order trials finished, which two workers may swap: go by seed.
    records = sorted(lines, key=lambda line: json.loads(line)["seed"])
    kept = json.loads(records[1]) | {"time_s": 99.0}  # marked: it must come from the journal
    part.mkdir()  # as a killed run leaves it: two trials, the last one cut off mid-line
    (part / "trials.jsonl").write_text(f"{header}\n{json.dumps(kept)}\n{records[2][:50]}")
    done = run(*args, "--trials", "3", "--out", str(part), "--resume")
    assert done.returncode == 0, done.stderr
    resumed = json.loads((part / "results.json").read_text())["trials"]
    expected = json.loads((full / "results.json").read_text())["trials"]
    assert [t["seed"] for t in resumed] == [0, 1, 2]
    assert resumed[1]["time_s"] == 99.0
    assert [resumed[0], resumed[2]] == [expected[0], expected[2]]
    assert len((part / "trials.jsonl").read_text().splitlines()) == 4
    done = run(*args, "--trials", "2", "--out", str(part), "--resume")
    assert done.returncode == 2 and "another evaluation" in done.stderr


def test_a_second_evaluation_into_a_folder_in_use_is_refused(tmp_path: Path) -> None:
    import fcntl

    journal = tmp_path / "out" / "trials.jsonl"
    journal.parent.mkdir()
    journal.write_text('{"spec": "the running evaluation\'s"}\n')
    with open(journal, "a") as held:  # what a running ppmc-eval holds
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
        done = run(
            "ppmc-eval", "scripted", "--maps", "flat", "--trials", "1", "--out", str(journal.parent)
        )
    assert done.returncode == 2 and "being written by another evaluation" in done.stderr
    assert journal.read_text() == '{"spec": "the running evaluation\'s"}\n'


def test_bad_inputs_give_one_line_errors(tmp_path: Path) -> None:
    done = run("ppmc-eval", str(tmp_path / "missing.onnx"), "--out", str(tmp_path / "o"))
    assert done.returncode == 2 and "does not exist" in done.stderr
    done = run("ppmc-eval", "scripted", "--maps", "9", "--out", str(tmp_path / "o"))
    assert done.returncode == 2 and "unknown map" in done.stderr
    done = run("ppmc-eval", "scripted", "--stuck-time", "-1", "--out", str(tmp_path / "o"))
    assert done.returncode == 2 and "--stuck-time must be >= 0" in done.stderr
    bad = _write(tmp_path / "bad.yaml", {"algo": "dqn"})
    done = run("ppmc-train", "--config", str(bad), "--out", str(tmp_path / "r"))
    assert done.returncode == 2 and "algo must be one of" in done.stderr
    done = run("ppmc-export", str(tmp_path), "--out", str(tmp_path / "x.onnx"))
    assert done.returncode == 2 and "no best_model.zip" in done.stderr


def _write(path: Path, content: object) -> Path:
    path.write_text(json.dumps(content) if path.suffix == ".json" else yaml.safe_dump(content))
    return path


@pytest.mark.parametrize(
    ("script_name", "extra", "failures"),
    [("time_to_360", [], 1), ("time_to_target", ["--max-failures", "1"], 2)],
    ids=["360", "target"],
)
def test_time_to_target_screens_each_checkpoint_until_its_failures_decide(
    tiny_run: Path, tmp_path: Path, script_name: str, extra: list[str], failures: int
) -> None:
    """benchmarks/time_to_360.py (paper, no failure allowed) and time_to_target.py (field, here
    one failure allowed) on a case no policy finishes in time (25 m at up to 0.2 m/s in 100 s):
    every checkpoint from 1024 steps on fails, each after exactly one failure more than allowed,
    with the wall time ppmc-train recorded for it; run again, it runs no trial more."""
    cases = _write(tmp_path / "far.json", {"far": [[18.0, 18.0]]})
    out = tmp_path / "ttt"
    script = Path(__file__).resolve().parents[2] / "benchmarks" / f"{script_name}.py"
    args = [sys.executable, str(script), str(tiny_run), "--maps", "flat", "--trials", "3"]
    args += ["--cases", str(cases), "--out", str(out), "--all", "--from-steps", "1024", *extra]
    done = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    doc = json.loads((out / f"{script_name}.json").read_text())
    # The tiny run has 1024 steps, or 2048 once the resume test has run on: go by its record.
    lines = (tiny_run / "checkpoints.jsonl").read_text().splitlines()
    recorded = {r["steps"]: r["wall_s"] for r in map(json.loads, lines) if r["steps"] >= 1024}
    assert [(r["steps"], r["wall_s"]) for r in doc["rows"]] == sorted(recorded.items())
    assert f"no checkpoint of {len(recorded)} met the protocol target" in done.stdout
    assert doc["first"] is None
    for row in doc["rows"]:
        assert row["passed"] == 0 and row["trials"] == 3 and row["run"] == failures
        assert row["spl"] is None and not row["met"]
        assert row["first_failure"]["failure"] == "timeout"
        journal = (out / str(row["steps"]) / "trials.jsonl").read_text().splitlines()
        assert len(journal) == 1 + failures  # the header and the failed trials
        assert json.loads(journal[0])["spec"]["sim_profile"] == (
            "paper" if script_name == "time_to_360" else "field"
        )
    journals = sorted(out.glob("*/trials.jsonl"))
    before = [p.read_text() for p in journals]
    again = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    assert [p.read_text() for p in journals] == before


def test_training_throughput_measures_the_limit_between_iterations(tmp_path: Path) -> None:
    """benchmarks/training_throughput.py on the tiny config: 4 iterations of 512 env steps, a
    limit slice before each (train()'s extra callbacks), 3 windows between them; the ratio it
    prints is the windows' steps over the limit's steps in the same time."""
    config = _write(tmp_path / "tiny.yaml", TINY)
    script = Path(__file__).resolve().parents[2] / "benchmarks" / "training_throughput.py"
    args = [sys.executable, str(script), "--config", str(config), "--steps", "2048"]
    done = subprocess.run(
        [*args, "--seconds", "0.3", "--rollout-workers", "2"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    (training,) = [line for line in lines if line.startswith("training, rollout_workers 2")]
    assert "1536 steps in" in training  # the 3 windows between the 4 slices
    rate = float(training.split()[3])
    (limit,) = [line for line in lines if "physics limit in 4 slices of 0.3 s" in line]
    mean_limit = float(limit.split("mean")[1].split()[0])
    (ratio_line,) = [line for line in lines if "training / physics limit" in line]
    ratio = float(ratio_line.split()[4])
    assert 0 < ratio < 2 and rate > 0 and mean_limit > 0
    assert ratio == pytest.approx(rate / mean_limit, rel=0.5)  # same windows, other weights
    assert any(line.startswith("  per iteration: rollout") for line in lines)


def test_training_throughput_weighs_each_window_by_its_time(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Three slices (steps so far, start, end, per-core rates) and two windows between them:
    1000 steps in 5 s at a limit of (40 + 60 + 300) / 2, 1000 in 3 s at (300 + 200) / 2."""
    import importlib.util

    path = Path(__file__).resolve().parents[2] / "benchmarks" / "training_throughput.py"
    spec = importlib.util.spec_from_file_location("training_throughput", path)
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, spec.name, bench)  # its dataclass looks itself up there
    spec.loader.exec_module(bench)
    slices = bench.Slices(
        marks=[
            (0, 0.0, 2.0, (40.0, 60.0)),
            (1000, 7.0, 9.0, (300.0,)),
            (2000, 12.0, 14.0, (200.0,)),
        ],
        rollout_ends=[6.0, 11.0],
    )
    assert slices.windows() == [(1000, 5.0, 200.0), (1000, 3.0, 250.0)]
    steps, seconds, ratio, each = slices.ratio()
    assert (steps, seconds) == (2000, 8.0)
    assert ratio == pytest.approx(2000 / (5 * 200 + 3 * 250))
    assert each == pytest.approx([1.0, 1000 / 3 / 250])
    assert slices.split_s() == (3.0, 1.0)  # rollouts 4 s and 2 s, updates 1 s each
