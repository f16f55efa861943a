# A sweep in a minute: two seeds of a tiny PPO run (1024 steps, two envs, evaluated on case 4 on
# the flat map), the smallest budget that reports twice. It shows the form and runs in the tests;
# a real sweep changes the base and the budget.
#   ppmc-sweep --config configs/sweeps/tiny.yaml --out runs/sweeps/tiny [--ray ADDRESS]
base: ../shipped/1_map1.yaml
overrides:
  total_timesteps: 1024
  n_envs: 2
  checkpoint_every_steps: 512
  eval_every_steps: 512
  eval_cases: ["4"]
  eval_maps: [flat]
  env: {map: flat}
  hyperparams: {n_steps: 256, batch_size: 128, n_epochs: 2}
search:
  seed: {grid: [3, 4]}
metric: eval_success_rate
mode: max
cpus_per_trial: 1
