# @package _global_
# Fig. 3c: the virtual-action gain λ. python run.py -m sweep=lambda
mlflow:
  experiment: sweep-lambda
hydra:
  sweeper:
    params:
      controller.error_gain: 0.01,0.1,0.3
