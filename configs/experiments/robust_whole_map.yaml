# robust_randomized.yaml with its episodes spread over the whole map: each starts anywhere in the
# central 26 m x 26 m (its waypoints in the 10 m perimeter around the start), where the
# perimeter at the origin shows the policy only the central 10 m x 10 m of each training map,
# and the protocol drives over 24 m x 20 m of it. 1 500 000 steps.
# `ppmc-train --config configs/experiments/robust_whole_map.yaml --out runs/robust_whole_map`
base: robust_randomized.yaml
total_timesteps: 1500000
env:
  start_area_half_m: 13.0    # + perimeter_half_m 5 = 18: the waypoints stay 3 m inside the map
