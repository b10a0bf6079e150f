# Exact planning on a learned MNIST gridworld reward, judged by the true digit reward (`ddt-lightning policy`).
#   ddt-lightning policy --config configs/policy_mnist.yaml --reward-ckpt <best.ckpt>   # a configs/mnist_digits.yaml fit
# No RL: finite-horizon value iteration over the env's own dynamics, on the learned reward of each cell's image.
method: planning
grids: 100                    # seeded grids (grid g is the env's reset(seed=seed + g)), cells from MNIST's test split
seed: 0
horizon: null                 # steps; null: the env's max_steps from the reward's data config
variants: [soft, hard]        # plan on the soft reward; hard is reported beside it
tracking:
  uri: sqlite:///mlruns/mlflow.db   # MLFLOW_TRACKING_URI and --tracking-uri override
  experiment: null                  # default: <the reward run's experiment>-policy (policy when it has none)
