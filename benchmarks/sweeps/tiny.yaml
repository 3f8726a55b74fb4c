# A smoke test of the sweep machinery: 2 trials of 400 env steps with tiny networks (a few minutes
# on 2 CPU cores, most of it compiling).   rewardlang sweep benchmarks/sweeps/tiny.yaml
out: runs/sweeps/tiny
steps: 400
specs: [specs/dmc/cheetah_run.rew]
families: [null, prc]
variants:
  tiny:
    preset: cpu-small
    config:
      agent: {warmup_steps: 100, critic_width: 32, actor_width: 16, batch_size: 16}
      eval_every: 200
      eval_episodes: 1
      log_every: 100
      checkpoint_every: 200
      buffer_capacity: 2000
      max_episode_steps: 100
cpus_per_trial: 1
