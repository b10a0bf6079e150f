# The neural baseline to configs/cartpole.yaml: the same data, trainer and optimiser, with an MLP reward
# (two hidden layers of 64 ReLU units) over (cart position, pole angle) in place of the depth-2 tree.
seed_everything: 0
test_after_fit: true          # evaluate the best checkpoint on the test split after fit
trainer:
  max_epochs: 40
  accelerator: auto            # a GPU when there is one; --trainer.accelerator cpu to pin the CPU
  deterministic: true
  log_every_n_steps: 50
  enable_model_summary: false
  profiler:                   # Lightning's default costs a measurable share of a small step; --trainer.profiler=simple to profile
    class_path: ddt_lightning.profiler.NullProfiler
  logger:
    class_path: ddt_lightning.tracking.MLFlowLogger
    init_args:
      experiment_name: cartpole_mlp
      tracking_uri: sqlite:///mlruns/mlflow.db   # MLFLOW_TRACKING_URI overrides this
      log_model: true                            # upload the checkpoints as run artifacts
  callbacks:
    - class_path: ddt_lightning.model_checkpoint.ModelCheckpoint   # Lightning's, with last.ckpt after every epoch
      init_args:
        monitor: val/pref_acc
        mode: max
        save_last: true
        filename: "best-{epoch}"
    - class_path: lightning.pytorch.callbacks.TQDMProgressBar
      init_args:
        refresh_rate: 20      # redrawing every step costs a measurable share of the tiny model's step time
    - class_path: ddt_lightning.threads.TorchThreads
      init_args:
        num_threads: 1        # tiny batches: more threads only add barrier waits (docs/performance.md, Threads)
    - class_path: ddt_lightning.diagnostics.callback.WriteDiagnostics   # figures/, alignment/, tree.txt/json
model:
  reward_net:
    class_path: ddt_lightning.MLPReward
    init_args:               # input_dim comes from the data
      hidden_sizes: [64, 64]
      activation: relu
  lr: 0.001
  weight_decay: 0.001
  balance_penalty: 0.0        # the balance penalty is a tree's
data:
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
