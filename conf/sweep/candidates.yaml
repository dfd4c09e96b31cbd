# @package _global_
# Fig. 9b: the number of candidate actions M. python run.py -m sweep=candidates
mlflow:
  experiment: sweep-candidates
hydra:
  sweeper:
    params:
      controller.num_candidates: 12,120,1200
