# The paper's MNIST gridworld experiment: digits {0, 1}, reward = digit, a depth-1 tree over the 784 pixels,
# R = (0, 1), Adam with lr 1e-3 and weight decay 0.05.  Trajectories are epsilon-greedy rollouts in a 5x5
# MNISTGridworld; pairs compare 8-step snippets.  Train/val images come from MNIST's train split (disjoint),
# test images from its test split.
seed_everything: 0
test_after_fit: true          # evaluate the best checkpoint on the test split after fit
trainer:
  max_epochs: 10
  accelerator: auto            # a GPU when there is one; --trainer.accelerator cpu to pin the CPU
  deterministic: true
  log_every_n_steps: 50
  enable_model_summary: false
  profiler:                   # Lightning's default costs a measurable share of a small step; --trainer.profiler=simple to profile
    class_path: ddt_lightning.profiler.NullProfiler
  logger:
    class_path: ddt_lightning.tracking.MLFlowLogger
    init_args:
      experiment_name: mnist
      tracking_uri: sqlite:///mlruns/mlflow.db   # MLFLOW_TRACKING_URI overrides this
      log_model: true                            # upload the checkpoints as run artifacts
  callbacks:
    - class_path: ddt_lightning.model_checkpoint.ModelCheckpoint   # Lightning's, with last.ckpt after every epoch
      init_args:
        monitor: val/pref_acc
        mode: max
        save_last: true
        filename: "best-{epoch}"
    - class_path: ddt_lightning.diagnostics.callback.WriteDiagnostics   # figures/, alignment/, tree.txt/json
model:
  reward_net:
    class_path: ddt_lightning.SoftDecisionTree
    init_args:               # input_dim comes from the data
      depth: 1
      num_classes: 2
      reward_range: [0.0, 1.0]
      reward_values: null
      beta: 1.0
      learn_beta: false
  lr: 0.001
  weight_decay: 0.05
  balance_penalty: 0.0
data:
  class_path: ddt_lightning.data.MNISTPreferenceDataModule
  init_args:
    root: ../shared/data      # holds MNIST/raw; relative to where you run
    download: true            # nothing is fetched when the four raw files are there
    digits: [0, 1]
    digit_rewards: null       # identity: reward = digit
    mode: gridworld
    grid_size: 5
    max_steps: 50
    policy: epsilon_greedy
    epsilon: 0.5
    min_length: 10            # sequences mode only
    max_length: 30            # sequences mode only
    num_train_trajectories: 300
    num_val_trajectories: 100
    num_test_trajectories: 100
    val_image_fraction: 0.2
    snippet_length: 8
    num_train_pairs: 2000
    num_val_pairs: 500
    num_test_pairs: 500
    temperature: 0.0
    flip_rate: 0.0
    ties: drop
    seed: 0
    batch_size: 32
    eval_batch_size: 256
