# Policies trained with PPO on a learned CartPole reward, judged by the true reward (`ddt-lightning policy`).
#   ddt-lightning policy --config configs/policy_cartpole.yaml --reward-ckpt <best.ckpt>   # or --reward-run <id>
# Flags override: --seeds --timesteps --variants --mlp-ckpt --start --workers --resume --tracking-uri --experiment.
method: ppo
horizon: 200                  # steps per episode; the env never terminates (an episode end would leak the reward)
start: standard               # standard (gymnasium's start) or side (CartPole: the cart starts at x0 in [2.35, 2.45])
variants: ["true", soft, hard]  # true: the true reward; soft/hard: the tree's readings; mlp: needs --mlp-ckpt
seeds: 5                      # training seeds 0..4, one run per variant and seed
timesteps: 100000             # PPO env steps per run
workers: 1                    # runs at once, each in its own process
eval:
  episodes: 20                # deterministic episodes per trained policy (and per seed of the random policy)
  seed: 10000                 # episode i resets with seed 10000 + i: disjoint from the training envs' seeds
ppo:                          # SB3 PPO's arguments: the RL zoo's CartPole-v1 settings, then SB3's defaults
  policy: MlpPolicy           # policy and value nets of two hidden layers of 64 (SB3's default net_arch)
  n_envs: 8                   # envs in the DummyVecEnv
  n_steps: 32                 # steps per env per rollout: 8 * 32 = 256 steps per update
  batch_size: 256
  n_epochs: 20
  gamma: 0.98
  gae_lambda: 0.8
  learning_rate: {schedule: linear, start: 1.0e-3, end: 0.0}   # the zoo's lin_1e-3
  clip_range: {schedule: linear, start: 0.2, end: 0.0}         # the zoo's lin_0.2
  clip_range_vf: null
  normalize_advantage: true
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  use_sde: false
  sde_sample_freq: -1
  target_kl: null
  stats_window_size: 100      # episodes averaged in rollout/ep_rew_mean (the learning curve)
  policy_kwargs: null
  device: cpu                 # the nets are tiny: the CPU is faster than a GPU's launch overhead
tracking:
  uri: sqlite:///mlruns/mlflow.db   # MLFLOW_TRACKING_URI and --tracking-uri override
  experiment: null                  # default: <the reward run's experiment>-policy (policy when it has none)
