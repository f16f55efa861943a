# Tried, not shipped: as 8_continue.yaml, with the actor first desaturated (its means fitted back
# inside the action clip, acting as before; trainer/saturation.py). Needs stage 7's run folder.
# `ppmc-train --config configs/experiments/9_desaturated.yaml --out runs/clover_ppo_desaturated`
base: 8_continue.yaml
desaturate_steps: 3000
