# Stage 3 of the shipped policy: stage 2 fine-tuned on Map 1 and six rough maps (random:100-199),
# model selection on Map 1 and the held-out random:189 (the test maps 2, 3 and random:1-99 are
# never trained or selected on). Needs stage 2's run folder (init_from).
# `ppmc-train --config configs/shipped/3_rough_maps.yaml --out runs/clover_ppo_rough`
base: 2_compliant_contact.yaml
seed: 3
total_timesteps: 500000
init_from: runs/clover_ppo_ft/best_model.zip
# env i on train_maps[i]: two on Map 1, six on the roughest maps of seeds 100-199
train_maps: ["1", "1", "random:195", "random:186", "random:134", "random:197", "random:148", "random:156"]
eval_maps: ["1", "random:189"]
eval_every_steps: 50000
