# The randomized recipe: experiments/robust_first_try.yaml (from_scratch.yaml on the `field`
# profile, the world drawn per episode over the robustness suite's quantities) with what its run
# pointed to (docs/experiments/robust-policy.md): the action noise kept to the end, low friction
# only on ground it can climb, a longer run, and held-out maps alone in the periodic evaluation.
# Trained once (revision ec72eb7), not shipped: docs/experiments/robust-policy.md.
# `ppmc-train --config configs/experiments/robust_randomized.yaml --out runs/robust_randomized`
# (named configs/clover_ppmc.yaml until ground_scan_steep_pivot.yaml's recipe shipped).
base: robust_first_try.yaml
total_timesteps: 2000000
low_noise_from_steps: 0     # the cut to std 0.1 doubled the training stalls in the first run
eval_maps: ["random:189", "random:353"]   # held-out maps; the first run's included Map 1
# A wheel at friction mu climbs a slope of at most mu. On the six rough maps 12-20 % of the
# ground is steeper than 0.3 and at most 1.5 % steeper than 0.5 (the gradient of
# load_terrain(MAP).heights_m), so friction below 0.5 is drawn on Map 1 only (none above 0.3).
map_randomize:
  random:1988: &rough {wheel_friction: [0.5, 1.25]}
  random:8061: *rough
  random:16878: *rough
  random:4024: *rough
  random:13399: *rough
  random:11892: *rough
