# @package _global_
# Does adaptation pay when the environment is unknown? (issue 29; docs/analysis.md, "Generalist and
# specialist settings"):
# the generalist settings, each scored on every cell of the adaptation design on the scored seeds.
# The adaptation study's runs (experiment/adaptation.yaml) under a label of their own, so they never
# mix with its table; the cell, the allocation and its setting come from the command line of
#     python -m pipelines.changing run      (pipelines/studies/changing/generalist.py, specialist.py)
defaults:
  - adaptation
  - _self_

experiment: generalist
