# Tried, not shipped: stage 7 trained on for 600 000 more steps, the same settings and another
# seed (docs/experiments/shipped-policy.md). Needs stage 7's run folder (init_from).
# `ppmc-train --config configs/experiments/8_continue.yaml --out runs/clover_ppo_continue`
base: ../shipped/7_stall_reflex.yaml
seed: 8
total_timesteps: 600000
init_from: runs/clover_ppo_reflex/final_model.zip
stall_reflex: null   # already in the weights
