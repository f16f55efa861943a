# The recipe to start from: 360/360 on the test in under 30 minutes of training from random
# weights (docs/experiments/from-scratch.md). Training is deterministic for a seed.
# `ppmc-train --config configs/from_scratch.yaml --out runs/from_scratch`
# `python benchmarks/time_to_360.py runs/from_scratch --from-steps 1050000 --recovery \
#   '{"maneuvers": [[[-1, -1, 2.5], [-1, 1, 1]]], "progress_window_s": 20, "stuck_trigger_s": 1, "mirror_stalled_s": 0.5}'`
base: experiments/scratch30.yaml
seed: 16
env:
  recovery:          # back up 2.5 s, then pivot 1 s (protocols/recovery.py)
    maneuvers: [[[-1.0, -1.0, 2.5], [-1.0, 1.0, 1.0]]]
  physics:
    physics_dt_s: 0.01      # tuned: a 10 ms step in training (evaluation uses the paper's 5 ms)
