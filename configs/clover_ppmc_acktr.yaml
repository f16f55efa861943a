# The paper's learner on the shipped recipe: clover_ppmc.yaml with ACKTR and Table I's settings
# (as acktr.yaml), to put beside PPO's results in the model card. Before it based on the
# shipped recipe it was trained on the first randomized recipe (experiments/robust_first_try.yaml,
# revision 97d49cb; docs/experiments/robust-policy.md, "The paper's learner"). On this recipe
# (revision 9b39539, 28 min): 339/360 on the field protocol against PPO's 346, not shipped
# (models/clover_ppmc.md, "The paper's learner").
# `ppmc-train --config configs/clover_ppmc_acktr.yaml --out runs/clover_ppmc_acktr`
base: clover_ppmc.yaml
algo: acktr
hyperparams: !replace     # Table I of the paper (trainer.acktr.ACKTR's defaults, spelled out)
  learning_rate: 0.25     # decays linearly to 0 (linear_decay)
  n_steps: 40
  gamma: 0.99
  ent_coef: 0.01
  vf_coef: 0.5
  kl_clip: 0.001
