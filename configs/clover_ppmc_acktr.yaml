# The paper's learner on the randomized recipe: experiments/robust_randomized.yaml with ACKTR
# and Table I's settings (as acktr.yaml), to put beside PPO's results in the model card.
# Trained once on the first recipe (experiments/robust_first_try.yaml, revision 97d49cb), not
# shipped (docs/experiments/robust-policy.md). Not run on the shipped recipe (clover_ppmc.yaml).
# `ppmc-train --config configs/clover_ppmc_acktr.yaml --out runs/clover_ppmc_acktr`
base: experiments/robust_randomized.yaml
algo: acktr
hyperparams: !replace     # Table I of the paper (trainer.acktr.ACKTR's defaults, spelled out)
  learning_rate: 0.25     # decays linearly to 0 (linear_decay)
  n_steps: 40
  gamma: 0.99
  ent_coef: 0.01
  vf_coef: 0.5
  kl_clip: 0.001
