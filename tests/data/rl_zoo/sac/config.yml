!!python/object/apply:collections.OrderedDict
- - - learning_starts
    - 500
  - - n_timesteps
    - 1500
  - - normalize
    - true
  - - policy
    - MlpPolicy
