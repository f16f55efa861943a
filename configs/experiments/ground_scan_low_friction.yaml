# Teaching the scan what to avoid: ground_scan_one_run.yaml (ego-36, the same seed, steps and
# reflex) with the wheels' friction drawn per episode in [0.3, 0.5] on the six rough maps
# (Map 1 keeps field's 0.5). A wheel at friction mu climbs a slope of at most mu: at field's 0.5
# only 0.3-1.3 % of these maps' ground is too steep, at 0.4 2.4-5.7 % and at 0.3 13-20 % (the
# gradient of load_terrain(MAP).heights_m), so the fail penalty meets ground to steer round
# often enough to teach it. The two runs differ only in the draw.
# `ppmc-train --config configs/experiments/ground_scan_low_friction.yaml --out runs/ground_scan_low_friction`
base: ground_scan_one_run.yaml
map_randomize:
  random:1988: &low {wheel_friction: [0.3, 0.5]}
  random:8061: *low
  random:16878: *low
  random:4024: *low
  random:13399: *low
  random:11892: *low
