# Zero-shot steering: RCRL on cheetah-run's `target_speed` family (run at v = 0..12 m/s) and on
# hopper-stand's `height` family (stand at h = 0.30..0.70 m), 3 seeds each (6 trials).
#
#   rewardlang sweep benchmarks/sweeps/zero_shot.yaml
#   rewardlang eval runs/sweeps/zero_shot/cheetah_run-simbav2-target_speed-s0 --family target_speed
#   rewardlang report runs/sweeps/zero_shot/*/ -o runs/sweeps/zero_shot/report
#
# Budget: cpu-small at 40k env steps (where steering already shows on this CPU), ~12 min per trial,
# about 1.2 h on 2 CPU cores. Scale it as benchmarks/sweeps/simbav2_prc.yaml says.
out: runs/sweeps/zero_shot
steps: 40000
specs:
  - {spec: specs/dmc/cheetah_run.rew, families: [target_speed]}
  - {spec: specs/dmc/hopper_stand.rew, families: [height]}
variants:
  simbav2:
    preset: cpu-small
seeds: [0, 1, 2]
