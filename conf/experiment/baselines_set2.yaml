# @package _global_
# Baselines of Set II (beyond the paper, issue 11 point 4): the paper's Set II (experiment/set2.yaml,
# Tables V-IX) under the experiment label baselines_set2. The type assignment, the robot speed and
# the group size vary per run; pipelines/baselines.py builds those runs from this file:
#     python -m pipelines.baselines run --store outputs/store --seeds 20
# With the sweep below, `python -m forage +experiment=baselines_set2 -m` runs the N = 15 column.
defaults:
  - set2
  - _self_

experiment: baselines_set2

hydra:
  sweeper:
    params:
      algorithm.assign: proportional,uniform     # proportional: Sec. IV-B (the paper)
      robot.speed: 0.1,0.3                       # 0.1: default; 0.3: the allocation cell of Set I
      seed: range(20)
