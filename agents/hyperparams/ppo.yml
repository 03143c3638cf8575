# PPO hyperparameters for QuarterBogie-v0, rl-baselines3-zoo style.
# `default` applies to every case; a placement key, then "<placement>-<actuator>",
# override it. Keys are PPO's keyword arguments, plus n_envs, n_timesteps, normalize
# and env (QuarterBogie-v0 keyword arguments).
# Chosen on the secondary placement (3 seeds, held-out random tracks), against the PID
# as it was then tuned (mixed tracks, 40 trials): 2 M steps with 16 k-step rollouts and
# lr 1e-4 gave a_w 18 % ± 9 below it; 400 k steps with 4 k-step rollouts and lr 3e-4
# gave 4 % ± 18. Training on random tracks (FRA 4 at 30 m/s) instead of `mixed` gave
# 21.5 % ± 1 and an episode cost below the PID's (171 vs 193; mixed: 209 ± 42), with
# no worse steps and bumps (seed 0). Against the PID tuned on these same random tracks
# (as now): 18.0 % ± 1. Tried on seed 0 and not kept: gSDE, log_std_init -2 and -0.5,
# gamma 0.98 (a_w 0.168, 0.142, 0.124, 0.086 against 0.086); effort weight 0.002
# (0.078, but +12.8 % on the PID tuned for it); learning_rate lin_3e-4 (0.083; primary
# 0.095 against 0.089); n_steps 2048 (primary 0.0895); random tracks of mixed's spectra
# and speeds (0.086, cost 242 against 176; the PID tuned on them: 0.109, cost 254).
# A default run trains in 2-4.5 min on 2 cores (117-263 s in fresh clones on two
# machines; README).
default:
  n_timesteps: 2000000
  n_envs: 16
  normalize: {norm_obs: true, norm_reward: true, gamma: 0.99}
  policy: MlpPolicy
  n_steps: 1024           # 16 x 1024 = 16 k steps (16 episodes' worth) per update
  batch_size: 1024
  n_epochs: 10
  learning_rate: 1.0e-4
  gamma: 0.99             # horizon ~1 s at dt = 10 ms: three coach periods
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  max_grad_norm: 0.5
  policy_kwargs: {net_arch: [64, 64], log_std_init: -1.0, ortho_init: true}
  env: {track: random, observation: sensors}

secondary: {}
primary: {}
both: {}

secondary-hydraulic:
  n_envs: 32
primary-hydraulic:
  n_envs: 32
# Both servos: rewards not normalised. VecNormalize scales rewards by the running std
# of the discounted return, which the first episodes (both cylinders near locked, a
# cost of thousands) set for the whole run. With it (seeds 0-2) PPO learned a_w
# 0.0636, +70.9 % on the PID, but moved the frame with large slow forces, at 3.6x
# LQG's cost (1.63x LQR's). Without it (seeds 0-2): a_w 0.0781, +64.2 %, at 1.83x
# LQG's cost and 0.83x LQR's. Also tried on seed 0, with it: 4 M steps (cost 2.55x
# LQG's), log_std_init -2 (3.83x), learning rate 3e-4 (3.47x), 16 envs (3.91x), gamma
# 0.995 (3.60x). Then `python tune_ppo.py --placement both --actuator hydraulic --trials
# 20 --timesteps 1000000 --threads 1` (two workers, stopped after 13 trials) found the
# settings below: at 2 M steps (seeds 0-2) a_w 0.0646, +70.4 % on the PID, at 1.09x
# LQG's cost and 0.49x LQR's, against the settings before (32 envs, 1024-step rollouts,
# lr 1e-4, gamma 0.99, [64, 64], log_std_init -1): a_w 0.0781 at 1.83x LQG's cost. A
# rollout is 16 times shorter (8 x 256 steps against 32 x 1024): the 2 M steps make 16
# times as many rollouts and 4 times as many gradient steps, so a run takes longer.
# (The PID margins here are against the PID before its re-tuning of 2026-12-18, with a
# force loop per cylinder: PPO is +34.0 % on that one.)
both-hydraulic:  # found by tune_ppo.py (trial 3 of 13, 1 M steps; see the notes above)
  n_envs: 8
  normalize: {norm_obs: true, norm_reward: false, gamma: 0.98}
  n_steps: 256
  batch_size: 256
  learning_rate: 5.444261777281745e-05
  gamma: 0.98
  gae_lambda: 0.98
  clip_range: 0.3
  policy_kwargs: {net_arch: [128, 128], log_std_init: -2.4229710000880877, ortho_init: true}
