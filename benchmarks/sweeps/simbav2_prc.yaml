# SimbaV2 vs SimbaV2 + RCRL-PRC on dm_control cheetah-run and walker-walk, 3 seeds each (12 trials).
#
#   rewardlang sweep benchmarks/sweeps/simbav2_prc.yaml            # from the repository root
#   rewardlang report runs/sweeps/simbav2_prc/*/ -o runs/sweeps/simbav2_prc/report
#
# Budget: cpu-small at 20k env steps is ~6 min per trial at ~60 env steps/s, about 1.5 h for the 12
# trials on 2 CPU cores (one trial at a time: JAX uses every core). To scale it, point `out` at a
# new directory (a finished trial resumed past its steps keeps its finished learning-rate schedule)
# and raise `steps` (the paper: 100k-1M with `preset: simbav2`, ~1.5 h per 100k-step trial on 2
# cores, minutes on a GPU with `gpus_per_trial: 1`); on a machine with many cores, set
# `cpus_per_trial` to run several trials at once; on a cluster pass `--address` (and put `out` on a
# filesystem every node shares). Ctrl-C stops it with checkpoints; rerunning resumes.
out: runs/sweeps/simbav2_prc
steps: 20000
specs:
  - specs/dmc/cheetah_run.rew
  - specs/dmc/walker_walk.rew
families: [null, prc]          # null: the SimbaV2 baseline; prc: RCRL with perturbed reward coefficients
variants:
  simbav2:
    preset: cpu-small
    config: {eval_every: 5000, eval_episodes: 5, eval_at_start: true}
seeds: [0, 1, 2]
