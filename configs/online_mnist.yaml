# Label efficiency on the MNIST 0-9 gridworld (`ddt-lightning online --config configs/online_mnist.yaml`): a depth-4
# tree over the images, an offline pool of the data module's training trajectories (no policy), 250 labels a round.
seed: 0
rounds: 4
labels:
  per_round: 250
candidate_factor: 20
selection:
  class_path: ddt_lightning.online.DisagreementSelection
  init_args:
    ensemble_size: 5
    discount_ties: false
labeller:
  class_path: ddt_lightning.online.SyntheticLabeller
  init_args:
    temperature: 0.0
    flip_rate: 0.0
reward_net:
  depth: 4
  num_classes: 10
  reward_range: [0.0, 9.0]    # class values 0..9: the digit
  beta: 1.0
  learn_beta: false
fit:
  steps: 200
  lr: 0.01
  weight_decay: 0.0
data:
  class_path: ddt_lightning.data.MNISTPreferenceDataModule
  init_args:
    root: ../shared/data      # holds MNIST/raw; relative to where you run
    download: true            # nothing is fetched when the four raw files are there
    digits: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
    mode: gridworld
    grid_size: 5
    max_steps: 50
    policy: epsilon_greedy
    epsilon: 0.5
    num_train_trajectories: 1000
    num_val_trajectories: 100
    num_test_trajectories: 200
    val_image_fraction: 0.2
    snippet_length: 8
    num_train_pairs: 1        # unused: the labels come from the loop's budget
    num_val_pairs: 500
    num_test_pairs: 500       # the held-out pairs of the pref_acc curve
    ties: drop
policy:
  timesteps: 0                # no policy: the pool stays the data module's trajectories
tracking:
  uri: sqlite:///mlruns/mlflow.db
  experiment: online-mnist
out_dir: online
