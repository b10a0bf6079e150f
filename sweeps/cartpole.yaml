# Sweep of the paper's CartPole tree: depth, routing beta (fixed or learnt), reward classes over the
# fixed range R = (0, 1), weight decay and learning rate.  Run with:
#   ddt-lightning sweep --config sweeps/cartpole.yaml
base_configs: [../configs/cartpole.yaml]   # fit configs, relative to this file; later ones override earlier
overrides:                                 # fixed dotted-key values for every trial
  trainer.accelerator: cpu                 # tiny trees: parallel workers on the CPU cores, not a GPU
study_name: cartpole-ddt
n_trials: 20                               # COMPLETE + PRUNED trials the study holds in the end
objective:
  metric: val/pref_acc                     # a trial scores its best epoch
  direction: maximize
  tie_break_metric: val/loss               # equal objectives rank by this, at the same epoch
  tie_break_direction: minimize
search_space:
  model.reward_net.init_args.depth: {type: int, low: 1, high: 4}
  model.reward_net.init_args.beta: {type: float, low: 0.3, high: 10.0, log: true}
  model.reward_net.init_args.learn_beta: {type: categorical, choices: [false, true]}
  model.reward_net.init_args.num_classes: {type: int, low: 2, high: 6}
  model.weight_decay: {type: float, low: 1.0e-6, high: 1.0e-2, log: true}
  model.lr: {type: float, low: 3.0e-4, high: 3.0e-2, log: true}
sampler:
  name: tpe
  seed: 0
  n_startup_trials: 6                      # random trials before TPE models the space
  multivariate: true                       # model the params jointly (depth and lr interact)
  constant_liar: true                      # parallel workers avoid sampling the same point
pruner:
  name: median
  n_startup_trials: 4                      # never prune before 4 trials have finished
  n_warmup_steps: 8                        # nor before a trial's epoch 8
storage:
  url: null                                # default: mlruns/optuna/<study_name>.journal; or --storage
  heartbeat_interval: 10                   # seconds between a running trial's heartbeats
  grace_period: 60                         # a trial silent this long is failed and retried
  max_retry: 2
mlflow:
  experiment_name: cartpole-sweep          # parent and child runs live here
torch_threads: 1                           # per worker: the tree is tiny, so workers, not threads, use the cores
