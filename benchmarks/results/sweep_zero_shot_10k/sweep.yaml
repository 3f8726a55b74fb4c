# Zero-shot steering: cheetah-run `target_speed`, hopper-stand `height`, 3 seeds, cpu-small at 10k env steps.
out: runs/sweeps/zero_shot_10k
steps: 10000
specs:
  - {spec: specs/dmc/cheetah_run.rew, families: [target_speed]}
  - {spec: specs/dmc/hopper_stand.rew, families: [height]}
variants:
  simbav2:
    preset: cpu-small
    config: {eval_every: 5000, eval_episodes: 5, eval_at_start: true}
seeds: [0, 1, 2]
