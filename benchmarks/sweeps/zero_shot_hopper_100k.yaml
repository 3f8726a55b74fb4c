# The steering study's hopper-stand `height` runs, longer: at 40k env steps (zero_shot.yaml) no seed
# stands yet. The same settings at 100k env steps, 3 seeds; resumable like every sweep.
#
#   nohup nice rewardlang sweep benchmarks/sweeps/zero_shot_hopper_100k.yaml &
#   for r in runs/sweeps/zero_shot_hopper_100k/*/; do rewardlang eval "$r" --episodes 2; done
#   rewardlang report runs/sweeps/zero_shot_hopper_100k/*/ -o benchmarks/results/steering_hopper_100k
#
# Budget: ~30 min per trial alone on 2 CPU cores.
out: runs/sweeps/zero_shot_hopper_100k
steps: 100000
specs:
  - {spec: specs/dmc/hopper_stand.rew, families: [height]}
variants:
  simbav2:
    preset: cpu-small
seeds: [0, 1, 2]
