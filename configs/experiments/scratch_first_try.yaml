# Tried, superseded by from_scratch.yaml: the shipped policy's final recipe (ego-21, the stall
# recovery in the loop, terrain and friction randomization, stuck criterion, fail penalty) in one
# run from random weights (docs/experiments/from-scratch.md).
# `ppmc-train --config configs/experiments/scratch_first_try.yaml --out runs/clover_ppo_scratch`
base: ../shipped/1_map1.yaml
seed: 12
total_timesteps: 700000
train_maps: ["1", "1", "random:195", "random:186", "random:134", "random:197", "random:148", "random:156"]
eval_maps: ["1", "random:189"]
eval_every_steps: 350000
env:
  layout: ego-21
  reward:
    fail: 50.0
  stuck_time_s: 2.0
  recovery: {}       # the default stall recovery (protocols/recovery.py)
  wheel_friction_range: [0.5, 1.25]   # per episode; model selection: physics.wheel_friction
