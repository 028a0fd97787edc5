# @package _global_
# Sensitivity map (beyond the paper, issue 7): where does the paper's Set II result hold?
# Starts from Set II exactly as the paper gives it (experiment/set2.yaml, Tables V-IX) and sweeps
# the VDR delta of P1, the object density and the robot speed, 8 seeds per cell:
#     python -m forage +experiment=sensitivity -m store.root=outputs/store
#     python -m pipelines.sensitivity --store outputs/store
# The experiment duration is not a sweep axis: every run lasts 600 s and the pipeline reads P1 at
# 150, 300 (Table VII) and 600 s from the trajectory samples. A trial's state at time t does not
# depend on how long it runs afterwards (per-step random streams, docs/model.md sec. 4), so P1 at
# t equals the final P1 of a run of duration t (tests/test_sensitivity.py checks it); three
# durations thus cost one run instead of three. The search time stays at Table VII's 25 s.
# Runs of one cell differ only in the seed, so forage's launcher simulates each cell as one batch.
defaults:
  - set2
  - _self_

experiment: sensitivity
timing:
  duration: 600.0

hydra:
  sweeper:
    params:
      algorithm.leave.delta: 0.0003,0.0015,0.006   # Table VIII: 0.0015
      swarm.objects: "[15,17],[30,35],[60,70]"     # Table V: [30, 35]
      robot.speed: 0.05,0.1,0.2                    # docs/model.md: 0.1 m/s (not in the paper)
      seed: range(8)
