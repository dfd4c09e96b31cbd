# @package _global_
# Fig. 3b: the cost width σc. python run.py -m sweep=sigma_c [hydra/launcher=joblib]
mlflow:
  experiment: sweep-sigma_c
hydra:
  sweeper:
    params:
      controller.sigma_c: 0.01,0.05,0.1,0.3,1.0
