# @package _global_
# Baselines of Set I (beyond the paper, issue 11 point 4): the paper's Set I (experiment/set1.yaml,
# Tables I-IV) under the experiment label baselines_set1. The learning rule of P1, the robot speed
# and the group size vary per run; pipelines/baselines.py builds those runs from this file:
#     python -m pipelines.baselines run --store outputs/store --seeds 20
# With the sweep below, `python -m forage +experiment=baselines_set1 -m` runs the N = 15 column
# (the paper's density needs arena and objects scaled with N, which a Hydra sweep cannot link).
defaults:
  - set1
  - _self_

experiment: baselines_set1

hydra:
  sweeper:
    params:
      algorithm.leave.rule: vdr,constant,fixed   # vdr: Algorithm 1 (the paper)
      robot.speed: 0.1,0.3                       # 0.1: default; 0.3: Set I allocates (sensitivity map)
      seed: range(20)
