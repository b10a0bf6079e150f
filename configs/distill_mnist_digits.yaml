# Distil a reward fit on the ten-digit MNIST gridworld (configs/mnist_digits.yaml, or an MLP on its data with
# --model.reward_net ddt_lightning.MLPReward) into that config's depth-6 tree of ten reward classes:
#   ddt-lightning distill --teacher-ckpt <best-*.ckpt> --config configs/distill_mnist_digits.yaml
# Flags override: --objective (preferences or regression) --steps --seed --tracking-uri --experiment.
seed: 0                       # the student's initial weights and its batches
objective:                    # --objective regression: MSE of the standardised per-state rewards
  class_path: ddt_lightning.distill.TeacherPreferences
  init_args:
    temperature: null         # null: the teacher's reward span over the student's (9 here)
    hard: false               # true: label each pair 1/0 by the teacher's order alone
student:                      # configs/mnist_digits.yaml's tree; input_dim (784) comes from the data
  depth: 6
  num_classes: 10
  reward_range: [0.0, 9.0]
  reward_values: null
  beta: 1.0
  learn_beta: false
fit:
  steps: 3000                 # Adam steps
  lr: 0.01
  weight_decay: 0.0
  batch_size: 256             # training pairs per step (a full batch would score ~100,000 images a step)
  threads: null               # torch's default: image batches use every core
data:                         # configs/mnist_digits.yaml's data (null: the data the teacher was fit on)
  class_path: ddt_lightning.data.MNISTPreferenceDataModule
  init_args:
    root: ../shared/data      # holds MNIST/raw; relative to where you run
    download: true            # nothing is fetched when the four raw files are there
    digits: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
    digit_rewards: null       # identity: reward = digit
    mode: gridworld
    grid_size: 5
    max_steps: 50
    policy: epsilon_greedy
    epsilon: 0.5
    min_length: 10            # sequences mode only
    max_length: 30            # sequences mode only
    num_train_trajectories: 2000
    num_val_trajectories: 100
    num_test_trajectories: 200
    val_image_fraction: 0.2
    snippet_length: 8
    num_train_pairs: 80000
    num_val_pairs: 5000
    num_test_pairs: 500
    temperature: 0.0
    flip_rate: 0.0
    ties: drop
    seed: 0
    batch_size: 32
    eval_batch_size: 256
tracking:
  uri: sqlite:///mlruns/mlflow.db   # MLFLOW_TRACKING_URI and --tracking-uri override
  experiment: null                  # default: <the teacher run's experiment>-distill (distill when it has none)
