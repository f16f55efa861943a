"""The shipped policy: a contract the runtime accepts, a model card, and it really drives."""

from __future__ import annotations

from pathlib import Path

import onnx
import pytest

from protocols.recovery import RecoverySettings
from runtime.policy import Policy
from trainer.config import TrainConfig
from trainer.env import CloverPpmcEnv, PpmcSettings
from trainer.evaluation.protocol import run_trial

MODELS = Path(__file__).resolve().parent.parent / "models"
CONFIGS = MODELS.with_name("configs")


def test_shipped_policy_is_a_small_contract_checked_onnx_model_of_its_recipe() -> None:
    """The shipped policy is what ``configs/clover_ppmc.yaml`` trains: its layout and the stall
    recovery it trains with are the ones in the model's contract; the policies shipped before
    it are kept beside it."""
    path = MODELS / "clover_ppmc.onnx"
    assert path.stat().st_size < 1_000_000
    onnx.checker.check_model(onnx.load(str(path)))
    policy = Policy(path)
    recipe = TrainConfig.load(CONFIGS / "clover_ppmc.yaml")
    assert recipe.init_from is None  # one run from random weights
    assert policy.contract.layout_name == recipe.env.layout == "ego-36"
    assert policy.contract.robot == "CLOVER"
    recovery = policy.contract.recovery  # run by whoever flies it
    assert recovery == recipe.env.recovery
    assert recovery.pivot_trigger_s > 0 and recovery.turn_toward_goal
    meta = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    assert meta["ppmc.algo"] == recipe.algo == "ppo" and meta["ppmc.training_run"]
    paper = Policy(MODELS / "clover_ppmc_paper.onnx")  # shipped before, for the paper profile
    assert paper.contract.layout_name == "ego-21"
    assert paper.contract.recovery == RecoverySettings()
    before = Policy(MODELS / "clover_ppmc_ego20.onnx")  # shipped before that
    assert before.contract.layout_name == "ego-20"
    for card in ("clover_ppmc.md", "clover_ppmc_paper.md"):
        text = (MODELS / card).read_text()
        assert "ppmc-train --config configs/" in text and "ppmc-eval" in text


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
