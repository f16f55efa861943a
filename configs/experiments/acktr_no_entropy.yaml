# The paper's learner on the shipped recipe (../clover_ppmc_acktr.yaml) without the entropy
# bonus, as PPO trains (ent_coef 0): under Table I's 0.01 ACKTR's action std rose from 1.0 to
# 2.2, so the deterministic mean it is evaluated with was never what it drove with. The two runs
# differ only here. Reported beside PPO on the trials ACKTR was reported on (the nine selection
# maps, trial seeds 114-120), not a candidate for shipping (robust-policy.md, "The paper's
# learner without the entropy bonus"). Its run (revision 6b74ca8, 1 694 s): 243 of the 252
# against PPO's 235 and Table I's 224, the action std falling to 0.91; a candidate from here on,
# by the rule fixed there.
# `ppmc-train --config configs/experiments/acktr_no_entropy.yaml --out runs/acktr_no_entropy`
base: ../clover_ppmc_acktr.yaml
hyperparams:
  ent_coef: 0.0
