# PMOLOC with the quadratic cost (Fig. 9d's comparison).
defaults:
  - pmoloc
  - _self_
name: pmoloc_quadratic
cost: quadratic
