# PPO hyperparameters for QuarterBogie-v0, rl-baselines3-zoo style.
# `default` applies to every case; a placement key, then "<placement>-<actuator>",
# override it. Keys are PPO's keyword arguments, plus n_envs, n_timesteps, normalize
# and env (QuarterBogie-v0 keyword arguments).
default:
  n_timesteps: 400000
  n_envs: 16
  normalize: {norm_obs: true, norm_reward: true, gamma: 0.99}
  policy: MlpPolicy
  n_steps: 256            # 16 x 256 = 4096 steps (4 episodes' worth) per update
  batch_size: 512
  n_epochs: 10
  learning_rate: 3.0e-4
  gamma: 0.99             # horizon ~1 s at dt = 10 ms: three coach periods
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs: {net_arch: [64, 64], log_std_init: -1.0, ortho_init: true}
  env: {track: mixed, observation: sensors}

secondary: {}
primary: {}
both:
  n_timesteps: 500000

secondary-hydraulic:
  n_envs: 32
primary-hydraulic:
  n_envs: 32
both-hydraulic:
  n_envs: 32
