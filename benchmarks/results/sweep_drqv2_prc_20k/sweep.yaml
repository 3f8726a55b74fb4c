# State-based DrQ-v2 vs DrQ-v2 + RCRL-PRC with a continuous family (each transition draws its own
# psi ~ loguniform(0.25, 4.0) per coefficient) on dm_control cartpole-swingup and walker-walk, 5
# seeds each (20 trials), with the paper's DrQ-v2 table (`drqv2`: batch 256 nominal + 256
# conditioned, 3-step returns, action repeat 2).
#
#   rewardlang sweep benchmarks/sweeps/drqv2_prc.yaml              # from the repository root
#   rewardlang report runs/sweeps/drqv2_prc/*/ -o runs/sweeps/drqv2_prc/report
#
# Budget: at 20k env steps a trial is 8000 updates (after the 4000 seed frames), ~4 min on 2 CPU
# cores, ~1.5 h for the 20 trials. The paper's budget is 1M frames: raise `steps` (and point `out` at
# a new directory) on a GPU with `gpus_per_trial: 1`.
out: runs/sweeps/drqv2_prc
steps: 20000
specs:
  - specs/dmc/cartpole_swingup.rew
  - specs/dmc/walker_walk.rew
families: [null, cont]         # null: the DrQ-v2 baseline; cont: RCRL with a continuous PRC family
variants:
  drqv2:
    agent: drqv2
    preset: drqv2
    config: {eval_every: 4000, eval_episodes: 5, eval_at_start: true, log_every: 2000}
seeds: [0, 1, 2, 3, 4]
