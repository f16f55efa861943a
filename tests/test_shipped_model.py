"""The shipped policy: a contract the runtime accepts, a model card, and it really drives."""

from __future__ import annotations

from pathlib import Path

import onnx
import pytest

from protocols.recovery import RecoverySettings
from runtime.policy import Policy
from trainer.env import CloverPpmcEnv, PpmcSettings
from trainer.evaluation.protocol import run_trial

MODELS = Path(__file__).resolve().parent.parent / "models"


def test_shipped_policy_is_a_small_contract_checked_onnx_model() -> None:
    path = MODELS / "clover_ppmc.onnx"
    assert path.stat().st_size < 1_000_000
    onnx.checker.check_model(onnx.load(str(path)))
    policy = Policy(path)
    assert policy.contract.layout_name == "ego-21"
    assert policy.contract.robot == "CLOVER"
    assert policy.contract.recovery == RecoverySettings()  # run by whoever flies it
    before = Policy(MODELS / "clover_ppmc_ego20.onnx")  # the policy shipped before, kept
    assert before.contract.layout_name == "ego-20"
    meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    assert meta["ppmc.algo"] == "ppo" and meta["ppmc.training_run"]
    card = (MODELS / "clover_ppmc.md").read_text()
    assert "ppmc-train --config configs/" in card and "ppmc-eval" in card


@pytest.mark.slow
def test_shipped_policy_drives_a_short_mission_on_an_unseen_map() -> None:
    """Ten start headings, not one: policies of this project have failed up to one trial in
    ten (317/360 for an earlier stage: docs/results.md), so one trial would test luck."""
    policy = Policy(MODELS / "clover_ppmc.onnx")
    c = policy.contract
    env = CloverPpmcEnv(PpmcSettings(map="random:7", layout=c.layout_name, recovery=c.recovery))
    trials = [
        run_trial(env, policy.act, "short", [(2.0, 1.0), (-1.0, 3.0)], seed=seed)
        for seed in range(10)
    ]
    env.close()
    done = [t for t in trials if t.success]
    assert len(done) >= 8, [t.failure for t in trials]
    assert min(t.spl for t in done) > 0.7
