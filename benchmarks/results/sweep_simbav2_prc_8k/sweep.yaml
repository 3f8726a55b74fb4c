# SimbaV2 vs SimbaV2 + RCRL-PRC, cheetah-run and walker-walk, 3 seeds, cpu-small at 8k env steps.
out: runs/sweeps/simbav2_prc_8k
steps: 8000
specs:
  - specs/dmc/cheetah_run.rew
  - specs/dmc/walker_walk.rew
families: [null, prc]
variants:
  simbav2:
    preset: cpu-small
    config: {eval_every: 2000, eval_episodes: 5, eval_at_start: true}
seeds: [0, 1, 2]
