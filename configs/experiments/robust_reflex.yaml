# The stall reflex stage (configs/shipped/7_stall_reflex.yaml) on the robust recipe's weights:
# robust_randomized.yaml's run (the world drawn per episode), a reflex fitted in (back up
# once stalled 1 s), then 300 000 steps of RL on the same recipe. Needs that run's folder.
# `ppmc-train --config configs/experiments/robust_reflex.yaml --out runs/robust_reflex`
base: robust_randomized.yaml
seed: 7
total_timesteps: 300000
init_from: runs/robust_randomized/final_model.zip
critic_warmup_steps: 0   # the critic comes with the weights
stall_reflex: {action: [-1.0, -1.0], after_s: 1.0, keep_below_s: 0.3, steps: 2000}
