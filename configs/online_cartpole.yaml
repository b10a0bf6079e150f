# The online preference loop on CartPole (`ddt-lightning online --config configs/online_cartpole.yaml`): each round
# collects trajectories (round 0: the data module's random rollouts; later: the current PPO policy, exploring),
# proposes candidate pairs without looking at any reward, asks for the ones the rule picks, and refits the tree.
# Flags override: --rounds --labels-per-round --selection --policy-timesteps --seed --out-dir --resume.
seed: 0                       # seeds the data, candidates, bootstraps, labeller and PPO
rounds: 4
labels:
  total: 600                  # labels over all rounds (or per_round: N, or a list of one budget per round)
  initial_share: 0.5          # round 0 takes this share; the rest follows the schedule
  schedule: constant          # constant, hyperbolic or inverse_quadratic (imitation's query_schedule)
candidate_factor: 20          # candidates proposed per label asked
selection:
  class_path: ddt_lightning.online.DisagreementSelection
  init_args:
    ensemble_size: 5          # bootstrap trees, fit together with the round's tree as one batched model
    discount_ties: false      # weight the variance by the share of members that predict no tie
labeller:
  class_path: ddt_lightning.online.SyntheticLabeller   # the paper's labeller, through the data's true reward
  init_args:
    temperature: 0.0
    flip_rate: 0.0
reward_net:                   # the SoftDecisionTree's settings (input_dim comes from the data)
  depth: 2
  num_classes: 2
  reward_range: [0.0, 1.0]
  beta: 1.0
  learn_beta: true
fit:                          # each round: full-batch Adam, warm-started from the last round's weights
  steps: 300
  lr: 0.01
  weight_decay: 0.001
data:                         # its train split is the first pool; its val and test pairs are the held-out pairs
  class_path: ddt_lightning.data.GymPreferenceDataModule
  init_args:
    env_id: CartPole-v1
    features: [0, 2]          # cart position, pole angle
    num_trajectories: 200
    horizon: 100
    val_fraction: 0.2
    test_fraction: 0.2
    snippet_length: 20
    num_train_pairs: 1        # unused: the labels come from the loop's budget
    num_val_pairs: 500
    num_test_pairs: 1000      # the held-out pairs of the pref_acc curve
    ties: drop
    cache_dir: .cache/ddt_lightning
policy:
  timesteps: 25000            # PPO env steps per round, continued across rounds; 0: no policy
  horizon: 200                # the fixed-horizon CartPole: 200 steps, never terminating
  trajectories: 40            # collected per round with the current policy
  exploration: 0.1            # share of random actions while collecting
  reward: tree                # tree (the round's reward) or ensemble_mean (the bootstrap trees' mean)
  std_bonus: 0.0              # ensemble_mean only: mean + std_bonus * std (imitation's alpha)
  eval:
    episodes: 20
    seed: 10000
  ppo:                        # SB3 PPO's arguments (the RL zoo's CartPole-v1 settings, constant rates)
    policy: MlpPolicy
    n_envs: 8
    n_steps: 32
    batch_size: 256
    n_epochs: 20
    gamma: 0.98
    gae_lambda: 0.8
    learning_rate: 1.0e-3
    clip_range: 0.2
    ent_coef: 0.0
    device: cpu
tracking:
  uri: sqlite:///mlruns/mlflow.db
  experiment: online-cartpole
out_dir: online               # round files go to online/<parent run id>/
