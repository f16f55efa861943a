# Tried, not shipped: stage 7 trained on for 300 000 steps with half the envs on rougher maps
# (docs/experiments/shipped-policy.md). Needs stage 7's run folder (init_from).
# `ppmc-train --config configs/experiments/10_rougher.yaml --out runs/clover_ppo_rougher`
base: 8_continue.yaml
seed: 10
total_timesteps: 300000
# four envs on the roughest maps of seeds 1000-1599
train_maps: ["1", "random:1311", "random:195", "random:186", "random:1341", "random:1580", "random:1506", "random:134"]
