# @package _global_
# Regime study of Set I (beyond the paper, issue 11): the paper's Set I exactly (experiment/set1.yaml,
# Tables I-IV) run for 5 x its 180 s, so that its claims can be read at 1x, 2x and 5x the paper's
# duration from the trajectory samples (a trial's state at t never depends on its future). What the
# paper leaves unstated (robot.speed, arena.side, swarm.object_radius, robot.heading_noise,
# timing.dt) varies per cell; pipelines/regime.py builds the cells from this file:
#     python -m pipelines.regime run --store outputs/store     (or: make regime)
# Run on its own, `python -m forage +experiment=regime_set1` is the default cell (cell 0).
defaults:
  - set1
  - _self_

experiment: regime_set1
timing:
  duration: 900.0       # 5 x Table III's 180 s
record:
  every: 180.0          # one sample per paper duration: 1x, 2x, ..., 5x
