# What covers more of cheetah-run's `target_speed` grid at the steering study's budget (40k env
# steps, nominal data only, seeds 0-2 as in zero_shot.yaml): the paper's full-size networks
# (`simbav2` preset), or twice the updates per env step at cpu-small (utd 4 for action repeat 2),
# against the study's own settings (cpu-small, utd 2) run again beside them. Resumable like every sweep.
#
#   nohup nice rewardlang sweep benchmarks/sweeps/zero_shot_levers.yaml &
#   for r in runs/sweeps/zero_shot_levers/*/; do rewardlang eval "$r" --episodes 2; done
#   rewardlang report runs/sweeps/zero_shot_levers/*/ -o benchmarks/results/steering_levers_40k
#
# Budget on 2 CPU cores: ~6 min per cpu-small trial, ~10 min per utd-4 trial, ~25 min per full-size trial.
out: runs/sweeps/zero_shot_levers
steps: 40000
specs:
  - {spec: specs/dmc/cheetah_run.rew, families: [target_speed]}
variants:
  cpu_small:
    preset: cpu-small
  cpu_small_utd4:
    preset: cpu-small
    config: {agent: {utd: 4}}
  simbav2_full:
    preset: simbav2
seeds: [0, 1, 2]
cpus_per_trial: 2
