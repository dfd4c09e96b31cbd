# @package _global_
# Fig. 9a/9c/9d: PMOLOC, PILCO, ILMPC (reconstruction) and the quadratic-cost PMOLOC on the
# same reference, seed and initial data. python run.py -m sweep=controllers
mlflow:
  experiment: sweep-controllers
hydra:
  sweeper:
    params:
      controller: pmoloc,pilco,ilmpc,pmoloc_quadratic
