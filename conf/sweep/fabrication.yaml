# @package _global_
# Fig. 6: three fabricated units of one design, same controller settings, no retuning.
mlflow:
  experiment: sweep-fabrication
hydra:
  sweeper:
    params:
      plant.unit: 0,1,2
