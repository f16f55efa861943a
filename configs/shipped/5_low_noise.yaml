# Stage 5 of the shipped policy: stage 4 fine-tuned with the action noise cut to std 0.1, so that
# training meets the stalls the deterministic policy drives into. Needs stage 4's run folder.
# `ppmc-train --config configs/shipped/5_low_noise.yaml --out runs/clover_ppo_lownoise`
# (the shipped run stopped at 400 000 steps and went on with `--resume`; its last model is
# exported as models/clover_ppmc_ego20.onnx, which stage 6 starts from)
base: 4_friction.yaml
seed: 5
total_timesteps: 800000
init_from: runs/clover_ppo_friction/best_model.zip
init_action_std: 0.1   # tuned: down from the learned ~0.5
