# @package _global_
# Fig. 9d: saturating vs quadratic cost, same reference, seed and initial data.
mlflow:
  experiment: sweep-costs
hydra:
  sweeper:
    params:
      controller: pmoloc,pmoloc_quadratic
