# The steep term on the paper policy's weights: ground_scan_finetune.yaml (its actor widened to
# ego-36, a fresh critic, 600 000 steps of RL on `field`) with ground_scan_steep.yaml's penalty
# for the ground under the rover beyond a slope of 0.4. That policy's failures on the
# held-out maps are stalls on slopes of 0.45-0.58 and timeouts, with few stalls on flat ground;
# ground_scan_steep's run from random weights halved the stalls on slopes and gained stalls on
# flat ground (docs/experiments/robust-policy.md). The two fine-tunes differ only in this term.
# `ppmc-train --config configs/experiments/ground_scan_finetune_steep.yaml --out runs/ground_scan_finetune_steep`
# `ppmc-export runs/ground_scan_finetune_steep/final_model.zip --out runs/ground_scan_finetune_steep.onnx --recovery`
base: ground_scan_finetune.yaml
env:
  reward:
    steep: 20.0
