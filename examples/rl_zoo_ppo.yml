# The project's PPO hyperparameters for QuarterBogie-v0 (agents/hyperparams/ppo.yml's
# default) in the RL Baselines3 Zoo's format, for training through the Zoo:
#
#   python -m rl_zoo3.train --algo ppo --env QuarterBogie-v0 --gym-packages rail_env \
#       -conf examples/rl_zoo_ppo.yml --env-kwargs "placement:'secondary'" "track:'random'"
#   python evaluate.py --model logs/ppo/QuarterBogie-v0_1
#
# The Zoo's sections are per env, not per placement or actuator: this is ppo.yml's
# default case, which train.py uses for every placement with the ideal and lag
# actuators; its hydraulic cases differ (n_envs 32; for both, the settings tune_ppo.py
# found: see ppo.yml). The Zoo evaluates its strings (normalize, policy_kwargs) as Python.
# tests/test_zoo.py checks these equal ppo.yml's.
QuarterBogie-v0:
  n_timesteps: 2000000
  n_envs: 16
  normalize: "{'norm_obs': True, 'norm_reward': True, 'gamma': 0.99}"
  policy: MlpPolicy
  n_steps: 1024
  batch_size: 1024
  n_epochs: 10
  learning_rate: 1.0e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=-1.0, ortho_init=True)"
