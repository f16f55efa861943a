"""Scale-out on Ray: ``ppmc-eval --ray`` and ``ppmc-sweep`` on a two-node Ray cluster started on
this machine (``ray.cluster_utils.Cluster``), through the real CLIs, against the local pool and
``ppmc-train``; the sweep file's validation; the one-line errors."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml

from trainer.sweep import load_sweep

REPO = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
TINY_SWEEP = REPO / "configs" / "sweeps" / "tiny.yaml"
SHIPPED_BASE = REPO / "configs" / "shipped" / "1_map1.yaml"


def _run(*args: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(BIN / args[0]), *args[1:]],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=timeout,
        check=False,
    )


def test_the_shipped_sweep_validates_into_two_seeds() -> None:
    sweep = load_sweep(TINY_SWEEP)
    assert [p for p in sweep.grid()] == [{"seed": 3}, {"seed": 4}]
    config = sweep.trial_config({"seed": 4})
    assert config["seed"] == 4 and config["hyperparams"]["n_steps"] == 256
    assert Path(config["base"]).is_file()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("search: [", "cannot read sweep"),
        ("base: ../shipped/1_map1.yaml\nsearch: {seed: {grid: [1]}}\nmetrc: x", "unknown key"),
        ("base: nowhere.yaml\nsearch: {seed: {grid: [1]}}", "base nowhere.yaml is not a file"),
        ("base: ../shipped/1_map1.yaml\nsearch: {sed: {grid: [1]}}", "unknown config key 'sed'"),
        (
            "base: ../shipped/1_map1.yaml\nsearch: {env.mapp: {grid: ['1']}}",
            "env has no 'mapp'",
        ),
        (
            "base: ../shipped/1_map1.yaml\nsearch: {env.reward.fial: {grid: [1.0]}}",
            r"trial env.reward.fial=1.0: .*fial",
        ),
        (
            "base: ../shipped/1_map1.yaml\nsearch: {algo: {grid: [ppo, dqn]}}",
            "trial algo=dqn: algo must be one of",
        ),
        ("base: ../shipped/1_map1.yaml\nsearch: {seed: {grid: []}}", "non-empty list"),
        ("base: ../shipped/1_map1.yaml\nsearch: {seed: [1, 2]}", "give one of grid"),
        (
            "base: ../shipped/1_map1.yaml\nsearch: {seed: {uniform: [2, 1]}}",
            "low < high",
        ),
        (
            "base: ../shipped/1_map1.yaml\nsearch: {seed: {grid: [1]}}\nalgorithm: optuna",
            "optuna samples its own values",
        ),
        (
            "base: ../shipped/1_map1.yaml\nsearch: {seed: {grid: [1]}}\nmetric: reward",
            "metric must be one of",
        ),
        (
            "base: ../shipped/1_map1.yaml\nsearch: {seed: {grid: [1]}}\nasha: {grace: 5}",
            "asha: takes",
        ),
        (
            "base: ../shipped/1_map1.yaml\nsearch: {total_timesteps: {grid: [1000]}}",
            "a trial would never report",
        ),
    ],
)
def test_a_bad_sweep_is_refused_in_one_line(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "sweep.yaml"
    path.write_text(text.replace("../shipped/1_map1.yaml", str(SHIPPED_BASE)))
    with pytest.raises(ValueError, match=message) as error:
        load_sweep(path)
    assert "\n" not in str(error.value) and str(path) in str(error.value)


@pytest.mark.parametrize(
    "command",
    [
        ["ppmc-eval", "scripted", "--out", "{out}", "--ray"],
        ["ppmc-sweep", "--config", str(TINY_SWEEP), "--out", "{out}"],
    ],
)
def test_without_ray_the_command_says_what_to_install(tmp_path: Path, command: list[str]) -> None:
    """Ray made unimportable, as on an install without the cluster extra."""
    target = "trainer.evaluation.cli" if command[0] == "ppmc-eval" else "trainer.sweep"
    code = (
        "import sys; sys.modules['ray'] = None; "
        f"from {target} import main; sys.exit(main(sys.argv[1:]))"
    )
    args = [a.replace("{out}", str(tmp_path / "out")) for a in command[1:]]
    done = subprocess.run(
        [sys.executable, "-c", code, *args], capture_output=True, text=True, cwd=REPO, check=False
    )
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert done.stderr.strip().splitlines()[-1] == (  # after pybullet's banner
        "error: --ray needs Ray, which is not installed: pip install 'ppmc-rover[cluster]' "
        "(in a checkout: pip install -e '.[cluster]')"
    )
    assert not (tmp_path / "out").exists()


def test_a_bad_address_is_refused_before_anything_runs(tmp_path: Path) -> None:
    done = _run("ppmc-eval", "scripted", "--out", str(tmp_path / "o"), "--ray", "no port")
    assert done.returncode == 2 and "--ray address must be auto or HOST:PORT" in done.stderr
    with socket.socket() as free:  # a port nothing listens at once closed
        free.bind(("127.0.0.1", 0))
        port = free.getsockname()[1]
    for command in (("ppmc-eval", "scripted"), ("ppmc-sweep", "--config", str(TINY_SWEEP))):
        done = _run(*command, "--out", str(tmp_path / "o"), "--ray", f"127.0.0.1:{port}")
        assert done.returncode == 2 and "Traceback" not in done.stderr
        assert (
            done.stderr.strip()
            .splitlines()[-1]
            .startswith(
                f"error: cannot join the Ray cluster at 127.0.0.1:{port}: nothing answers there"
            )
        )
    assert not (tmp_path / "o").exists()


def test_the_runtime_packages_never_import_ray() -> None:
    """Every module of protocols, runtime and ground_station imported: Ray is not among what
    they pull in (the onboard computer installs none of it)."""
    code = (
        "import importlib, json, pkgutil, sys\n"
        "for name in ('protocols', 'runtime', 'ground_station'):\n"
        "    package = importlib.import_module(name)\n"
        "    for info in pkgutil.walk_packages(package.__path__, name + '.'):\n"
        "        importlib.import_module(info.name)\n"
        "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, check=True
    )
    top_level = set(json.loads(done.stdout.strip().splitlines()[-1]))
    assert "runtime" in top_level and "ground_station" in top_level
    assert "ray" not in top_level and "optuna" not in top_level


@pytest.fixture(scope="module")
def cluster() -> Iterator[str]:
    """Two Ray nodes of one CPU each on this machine; the address the CLIs join."""
    from ray.cluster_utils import Cluster

    nodes = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    try:
        nodes.add_node(num_cpus=1)
        nodes.wait_for_nodes()
        yield str(nodes.address)
    finally:
        nodes.shutdown()


def _trials(out: Path) -> list[dict[str, object]]:
    return list(json.loads((out / "results.json").read_text())["trials"])


def _journal(path: Path) -> tuple[str, list[str]]:
    header, *lines = path.read_text().splitlines()
    return header, sorted(lines)


@pytest.mark.slow
def test_an_evaluation_on_the_cluster_equals_the_local_pool(
    cluster: str, p_controller_onnx: Path, tmp_path: Path
) -> None:
    cases = tmp_path / "cases.json"
    cases.write_text(json.dumps({"short": [[1.0, 0.5]], "two": [[-1.0, 1.0], [0.0, 2.0]]}))
    args = [str(p_controller_onnx), "--maps", "flat", "1", "--trials", "2"]
    args += ["--cases", str(cases), "--no-progress"]
    pool, ray = tmp_path / "pool", tmp_path / "ray"
    done = _run("ppmc-eval", *args, "--out", str(pool), "--workers", "2")
    assert done.returncode == 0, done.stderr
    done = _run("ppmc-eval", *args, "--out", str(ray), "--ray", cluster)
    assert done.returncode == 0, done.stderr
    assert _trials(ray) == _trials(pool)  # every trial's result, to the bit
    assert len(_trials(ray)) == 8
    doc, pool_doc = (json.loads((p / "results.json").read_text()) for p in (ray, pool))
    assert doc["rows"] == pool_doc["rows"] and doc["protocol"] == pool_doc["protocol"]
    assert _journal(ray / "trials.jsonl") == _journal(pool / "trials.jsonl")  # paths too
    assert (ray / "table.md").read_text() == (pool / "table.md").read_text()
    for figure in ("fig5_all_trials_mapflat.png", "fig6_paths_per_case_and_map.png"):
        assert (ray / figure).stat().st_size > 5_000
    # An interrupted evaluation (its last trial lost) resumes on the cluster, running only that.
    journal = ray / "trials.jsonl"
    lines = journal.read_text().splitlines()
    journal.write_text("\n".join(lines[:-1]) + "\n")
    done = _run("ppmc-eval", *args, "--out", str(ray), "--ray", cluster, "--resume")
    assert done.returncode == 0, done.stderr
    assert _journal(journal) == _journal(pool / "trials.jsonl")
    assert journal.read_text().splitlines()[:-1] == lines[:-1]


@pytest.mark.slow
def test_a_suite_on_the_cluster_equals_the_local_pool(cluster: str, tmp_path: Path) -> None:
    suite = tmp_path / "suite.yaml"
    suite.write_text(
        "maps: [flat]\ncells:\n  nominal: {}\n  slippery: {perturb: {wheel_friction: 0.3}}\n"
    )
    cases = tmp_path / "cases.json"
    cases.write_text(json.dumps({"short": [[1.0, 0.5]]}))
    args = ["scripted", "--suite", str(suite), "--trials", "2", "--cases", str(cases)]
    pool, ray = tmp_path / "pool", tmp_path / "ray"
    done = _run("ppmc-eval", *args, "--out", str(pool), "--no-progress")
    assert done.returncode == 0, done.stderr
    done = _run("ppmc-eval", *args, "--out", str(ray), "--no-progress", "--ray", cluster)
    assert done.returncode == 0, done.stderr
    ray_doc, pool_doc = (json.loads((p / "results.json").read_text()) for p in (ray, pool))
    assert ray_doc["cells"] == pool_doc["cells"] and len(ray_doc["cells"]) == 2
    for cell in ("nominal", "slippery"):
        journal = Path("cells") / cell / "trials.jsonl"
        assert _journal(ray / journal) == _journal(pool / journal)
    assert (ray / "suite_heatmap.png").stat().st_size > 5_000


@pytest.mark.slow
def test_a_two_trial_sweep_on_the_cluster_trains_what_ppmc_train_trains(
    cluster: str, tmp_path: Path
) -> None:
    import torch
    from stable_baselines3 import PPO

    out = tmp_path / "sweep"
    sweep = ("ppmc-sweep", "--config", str(TINY_SWEEP), "--out", str(out))
    done = _run(*sweep, "--ray", cluster, "--no-progress")
    assert done.returncode == 0, done.stderr
    summary = json.loads((out / "summary.json").read_text())
    trials = summary["trials"]
    assert sorted(t["params"]["seed"] for t in trials) == [3, 4]
    assert [t["status"] for t in trials] == ["done", "done"]
    for trial in trials:
        run = out / "trials" / trial["trial"]
        for name in ("config.yaml", "final_model.zip", "best_model.zip", "evaluations.jsonl"):
            assert (run / name).is_file(), name
        reported = [r["steps"] for r in trial["reports"]]
        assert reported == [512, 1024]  # each periodic evaluation, reported as it was made
        evaluations = (run / "evaluations.jsonl").read_text().splitlines()
        rates = [json.loads(e)["success_rate"] for e in evaluations]
        assert [r["eval_success_rate"] for r in trial["reports"]] == rates
    table = (out / "summary.md").read_text()
    assert "| 1 | " in table and "| 2 | " in table and "| seed |" in table
    assert (out / "best_trials.png").stat().st_size > 5_000

    # A trial is a ppmc-train run: its sweep_trial.yaml trains the same weights, to the bit.
    seed3 = next(t for t in trials if t["params"]["seed"] == 3)
    run = out / "trials" / seed3["trial"]
    direct = tmp_path / "direct"
    done = _run(
        "ppmc-train", "--config", str(run / "sweep_trial.yaml"), "--out", str(direct),
        "--no-progress",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    swept = PPO.load(run / "final_model.zip", device="cpu").policy.state_dict()
    trained = PPO.load(direct / "final_model.zip", device="cpu").policy.state_dict()
    assert all(torch.equal(swept[k], trained[k]) for k in trained)
    assert (run / "evaluations.jsonl").read_text().count("\n") == 2

    # The run folder evaluates on the cluster as in the pool (the model's files travel).
    cases = tmp_path / "cases.json"
    cases.write_text(json.dumps({"short": [[1.0, 0.5]]}))
    args = [str(run), "--maps", "flat", "--trials", "2", "--cases", str(cases), "--no-progress"]
    done = _run("ppmc-eval", *args, "--out", str(tmp_path / "ep"))
    assert done.returncode == 0, done.stderr
    done = _run("ppmc-eval", *args, "--out", str(tmp_path / "er"), "--ray", cluster)
    assert done.returncode == 0, done.stderr
    assert _trials(tmp_path / "er") == _trials(tmp_path / "ep")

    # The same sweep again is refused; --resume of a finished one trains nothing more.
    again = _run(*sweep, "--ray", cluster, "--no-progress")
    assert again.returncode == 2 and "--resume continues it" in again.stderr
    before = (run / "checkpoints.jsonl").read_text()
    resumed = _run(*sweep, "--ray", cluster, "--no-progress", "--resume")
    assert resumed.returncode == 0, resumed.stderr
    assert (run / "checkpoints.jsonl").read_text() == before
    assert json.loads((out / "summary.json").read_text())["trials"] == trials


@pytest.mark.slow
def test_an_interrupted_sweep_resumes_from_its_checkpoints(tmp_path: Path) -> None:
    """On the Ray it starts itself (no --ray): the shipped tiny sweep made 2048 steps long,
    Ctrl-C once both trials have reported their first evaluation (after their first
    checkpoint), then --resume trains the unfinished ones on from their last checkpoint, every
    evaluation reported once. (Tune lets running trials go on for a few seconds while it
    stops, so a trial may finish in that time; the outcome is the same.)"""
    import signal
    import time

    raw = yaml.safe_load(TINY_SWEEP.read_text())
    raw["base"] = str(SHIPPED_BASE)
    raw["overrides"]["total_timesteps"] = 2048
    config = tmp_path / "longer.yaml"
    config.write_text(yaml.safe_dump(raw))
    out = tmp_path / "sweep"
    sweep = ["ppmc-sweep", "--config", str(config), "--out", str(out), "--no-progress"]
    first = subprocess.Popen(
        [str(BIN / sweep[0]), *sweep[1:]],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 300
    while len(list(out.glob("trials/*/sweep_progress.jsonl"))) < 2:  # both reported at 512
        if first.poll() is not None or time.monotonic() > deadline:
            first.kill()
            raise AssertionError(f"no reports: {first.communicate()[1]}")
        time.sleep(0.2)
    first.send_signal(signal.SIGINT)
    _, stderr = first.communicate(timeout=120)
    statuses = [t["status"] for t in json.loads((out / "summary.json").read_text())["trials"]]
    assert set(statuses) <= {"unfinished", "done"} and len(statuses) == 2, statuses
    if "unfinished" in statuses:
        assert first.returncode == 1 and "--resume continues the sweep" in stderr
    resumed = _run(*sweep, "--resume")
    assert resumed.returncode == 0, resumed.stderr
    for trial in json.loads((out / "summary.json").read_text())["trials"]:
        assert trial["status"] == "done"
        assert [r["steps"] for r in trial["reports"]] == [512, 1024, 1536, 2048]
        run = out / "trials" / trial["trial"]
        lines = (run / "checkpoints.jsonl").read_text().splitlines()
        assert [json.loads(x)["steps"] for x in lines] == [512, 1024, 1536, 2048]  # none twice


def test_optuna_and_asha_are_what_a_sweep_file_asks_for(tmp_path: Path) -> None:
    from ray.tune.schedulers import ASHAScheduler
    from ray.tune.search.optuna import OptunaSearch

    from trainer.sweep import _tune_config

    raw = yaml.safe_load(TINY_SWEEP.read_text())
    raw |= {
        "base": str(SHIPPED_BASE),
        "search": {"hyperparams.learning_rate": {"loguniform": [1.0e-4, 1.0e-3]}},
        "algorithm": "optuna",
        "samples": 3,
        "metric": "eval_mean_time_s",
        "mode": "min",
        "asha": {"grace_period_steps": 512, "reduction_factor": 3},
    }
    path = tmp_path / "optuna.yaml"
    path.write_text(yaml.safe_dump(raw))
    config = _tune_config(load_sweep(path))
    assert isinstance(config.search_alg, OptunaSearch) and config.num_samples == 3
    assert isinstance(config.scheduler, ASHAScheduler)
    assert (config.metric, config.mode) == ("eval_mean_time_s", "min")
    assert config.scheduler._max_t == 1024 and config.scheduler._reduction_factor == 3
