# field_nominal.yaml (the nominal `field` world, nothing drawn per episode) with the shipped
# recipe's low-noise phase late in one longer run: the action std set to low_noise_std (0.1) at
# 1 500 000 of 2 500 000 steps, so the last million steps train on nearly deterministic actions
# (docs/experiments/robust-policy.md, "What to try next").
# `ppmc-train --config configs/experiments/field_nominal_long.yaml --out runs/field_nominal_long`
base: field_nominal.yaml
total_timesteps: 2500000
low_noise_from_steps: 1500000
