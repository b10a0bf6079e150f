# Distil the MLP baseline (configs/cartpole_mlp.yaml) into the paper's depth-2 tree (configs/cartpole.yaml):
#   ddt-lightning distill --teacher-ckpt <the MLP's best-*.ckpt> --config configs/distill_cartpole.yaml
# Flags override: --objective (preferences or regression) --steps --seed --tracking-uri --experiment.
seed: 0                       # the student's initial weights and its batches
objective:                    # --objective regression: MSE of the standardised per-state rewards
  class_path: ddt_lightning.distill.TeacherPreferences
  init_args:
    temperature: null         # null: the teacher's reward span over the student's (the tree's span is 1)
    hard: false               # true: label each pair 1/0 by the teacher's order alone
student:                      # the paper config's tree; input_dim comes from the data
  depth: 2
  num_classes: 2
  reward_range: [0.0, 1.0]
  reward_values: null
  beta: 1.0
  learn_beta: true
fit:
  steps: 3000                 # Adam steps
  lr: 0.01
  weight_decay: 0.0
  batch_size: null            # null: full batches (2,000 training pairs, ~12,000 training states)
  threads: 1                  # tiny batches: more threads only add barrier waits (docs/performance.md, Threads)
data:                         # the paper config's data (null: the data the teacher was fit on)
  class_path: ddt_lightning.data.GymPreferenceDataModule
  init_args:
    env_id: CartPole-v1
    features: [0, 2]          # cart position, pole angle
    true_reward:
      class_path: ddt_lightning.data.CartPoleUprightReward
      init_args:
        x_limit: 2.4
        angle_limit_deg: 12.0
    num_trajectories: 200
    horizon: 100
    val_fraction: 0.2
    test_fraction: 0.2
    snippet_length: 20
    num_train_pairs: 2000
    num_val_pairs: 500
    num_test_pairs: 500
    temperature: 0.0
    flip_rate: 0.0
    ties: drop
    seed: 0
    cache_dir: .cache/ddt_lightning
    batch_size: 32
    eval_batch_size: 512
tracking:
  uri: sqlite:///mlruns/mlflow.db   # MLFLOW_TRACKING_URI and --tracking-uri override
  experiment: null                  # default: <the teacher run's experiment>-distill (distill when it has none)
