# The paper's learner on the shipped recipe (../clover_ppmc_acktr.yaml) without the entropy
# bonus, as PPO trains (ent_coef 0): under Table I's 0.01 ACKTR's action std rose from 1.0 to
# 2.2, so the deterministic mean it is evaluated with was never what it drove with. The two runs
# differ only here. Its run (revision 6b74ca8, 1 694 s), on the nine selection maps with trial
# seeds 114-120 that ACKTR was reported on: 243 of 252 against PPO's 235 and Table I's 224, the
# action std falling to 0.91. A candidate, decided on new seeds by the rule fixed before they ran
# (robust-policy.md, "The paper's learner without the entropy bonus").
# `ppmc-train --config configs/experiments/acktr_no_entropy.yaml --out runs/acktr_no_entropy`
base: ../clover_ppmc_acktr.yaml
hyperparams:
  ent_coef: 0.0
