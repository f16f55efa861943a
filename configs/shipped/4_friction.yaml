# Stage 4 of the shipped policy: stage 3 fine-tuned with the wheel friction drawn per episode
# (domain randomization). Needs stage 3's run folder (init_from).
# `ppmc-train --config configs/shipped/4_friction.yaml --out runs/clover_ppo_friction`
base: 3_rough_maps.yaml
seed: 4
total_timesteps: 600000
init_from: runs/clover_ppo_rough/best_model.zip
env:
  wheel_friction_range: [0.5, 1.25]   # per episode; model selection: physics.wheel_friction
