# The steering study's cheetah-run `target_speed` runs, collecting under the family instead of the
# nominal (`explore_family`: each episode acts under a member drawn for it), to see whether commands
# above the nominal policy's own speed get data of their own and so get learned. Same settings and
# seeds as zero_shot.yaml otherwise; resumable like every sweep.
#
#   nohup nice rewardlang sweep benchmarks/sweeps/zero_shot_explore.yaml &
#   for r in runs/sweeps/zero_shot_explore/*/; do rewardlang eval "$r" --episodes 2; done
#   rewardlang report runs/sweeps/zero_shot_explore/*/ -o benchmarks/results/steering_explore_40k
#
# Budget: ~12 min per trial alone on 2 CPU cores.
out: runs/sweeps/zero_shot_explore
steps: 40000
specs:
  - {spec: specs/dmc/cheetah_run.rew, families: [target_speed]}
variants:
  simbav2_explore:
    preset: cpu-small
    config: {explore_family: true}
seeds: [0, 1, 2]
cpus_per_trial: 2
