# The shipped policy's recipe, in one run from random weights:
# experiments/ground_scan_steep_pivot.yaml (the `field` profile, layout ego-36 with the terrain
# sensor's scan of the ground ahead, a reward term per step on ground steeper than 0.4, a stall
# reflex fitted at 1 000 000 steps, and the stall recovery's pivot trigger and turn toward the
# goal in its own recovery; 1 300 000 steps, seed 16). Its run at revision 7023102 (28 min on 2
# cores), exported as it ended, is models/clover_ppmc.onnx: models/clover_ppmc.md.
# `ppmc-train --config configs/clover_ppmc.yaml --out runs/clover_ppmc`
# `ppmc-export runs/clover_ppmc/final_model.zip --out models/clover_ppmc.onnx`
base: experiments/ground_scan_steep_pivot.yaml
