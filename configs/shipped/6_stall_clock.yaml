# Stage 6 of the shipped policy: stage 5's exported actor given the ego-21 layout (ego-20 plus
# the stall clock, starting at zero weight), its fresh critic trained alone at first.
# Starts from models/clover_ppmc_ego20.onnx (in the repository; no run folder needed).
# `ppmc-train --config configs/shipped/6_stall_clock.yaml --out runs/clover_ppo_stallclock`
base: 5_low_noise.yaml
seed: 6
total_timesteps: 600000
init_from: models/clover_ppmc_ego20.onnx
critic_warmup_steps: 50000   # only the critic learns at first: the ONNX file has no critic
env:
  layout: ego-21
