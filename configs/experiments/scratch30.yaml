# Tried, superseded by from_scratch.yaml: scratch_first_try.yaml with the rollout workers, a
# low-noise phase and rougher maps (docs/experiments/from-scratch.md).
# `ppmc-train --config configs/experiments/scratch30.yaml --out runs/clover_ppo_scratch30`
base: scratch_first_try.yaml
total_timesteps: 1400000
rollout_workers: 2     # whole rollouts in 2 worker processes (trainer.rollouts)
low_noise_from_steps: 1000000   # tuned: then the action std is low_noise_std
low_noise_std: 0.1
# the six roughest random maps of seeds 200-19999
train_maps: ["1", "1", "random:1988", "random:8061", "random:16878", "random:4024", "random:13399", "random:11892"]
