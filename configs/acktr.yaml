# The paper's learner: ACKTR with Table I's settings, on stage 1's env and network so that it
# compares with PPO like for like. `ppmc-train --config configs/acktr.yaml --out runs/clover_acktr`
base: shipped/1_map1.yaml
algo: acktr
n_envs: 8                 # the paper used 32; 8 keeps 2 cores busy without thrashing
hyperparams: !replace     # Table I of the paper (trainer.acktr.ACKTR's defaults, spelled out)
  learning_rate: 0.25     # decays linearly to 0 (linear_decay)
  n_steps: 40
  gamma: 0.99
  ent_coef: 0.01
  vf_coef: 0.5
  kl_clip: 0.001
