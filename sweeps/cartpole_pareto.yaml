# Accuracy against size: the paper's CartPole tree over depth 1..6, routing beta, weight decay and learning rate,
# maximising val/pref_acc and minimising the best checkpoint's effective internal nodes (a multi-objective study:
# no pruner, see docs/sweeps.md).  Run with:
#   ddt-lightning sweep --config sweeps/cartpole_pareto.yaml
base_configs: [../configs/cartpole.yaml]   # fit configs, relative to this file; later ones override earlier
overrides:                                 # fixed dotted-key values for every trial
  trainer.accelerator: cpu                 # tiny trees: trials on the CPU cores, not a GPU
  trainer.max_epochs: 25                   # well past where the paper config's val/pref_acc levels off
  # The config's callbacks less WriteDiagnostics, whose figures cost more than a deep trial's fit; the sweep measures
  # the effective size and EPIC itself, and `ddt-lightning explain` draws a chosen trial's figures.
  trainer.callbacks:
    - class_path: ddt_lightning.model_checkpoint.ModelCheckpoint   # Lightning's, with last.ckpt after every epoch
      init_args: {monitor: val/pref_acc, mode: max, save_last: true, filename: "best-{epoch}"}
    - class_path: ddt_lightning.threads.TorchThreads
      init_args: {num_threads: 1}
study_name: cartpole-pareto
n_trials: 20                               # COMPLETE trials the study holds in the end
objectives:                                # the first is the one the study figures show
  - {metric: val/pref_acc, direction: maximize}      # the best epoch's value
  - {metric: effective_nodes, direction: minimize}   # the best checkpoint's effective tree, on the training states
search_space:
  model.reward_net.init_args.depth: {type: int, low: 1, high: 6}
  model.reward_net.init_args.beta: {type: float, low: 0.3, high: 10.0, log: true}
  model.weight_decay: {type: float, low: 1.0e-6, high: 1.0e-2, log: true}
  model.lr: {type: float, low: 3.0e-4, high: 3.0e-2, log: true}
sampler:
  name: tpe                                # multi-objective TPE
  seed: 0
  n_startup_trials: 6                      # random trials before TPE models the space
  multivariate: true                       # model the params jointly (depth and lr interact)
  constant_liar: true                      # parallel workers avoid sampling the same point
storage:
  url: null                                # default: mlruns/optuna/<study_name>.journal; or --storage
  heartbeat_interval: 10
  grace_period: 60
  max_retry: 2
mlflow:
  experiment_name: cartpole-pareto         # parent and child runs live here
torch_threads: 1                           # per worker: the tree is tiny, so workers, not threads, use the cores
