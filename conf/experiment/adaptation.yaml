# @package _global_
# When does adaptation pay? (beyond the paper, issue 16): the paper's Set I (experiment/set1.yaml,
# Tables I-IV) in its fixed 3 m arena with its 30 + 35 objects, run for 5 x its 180 s so that every
# quantity can be read at 1x and 5x the paper's duration. The group size, the robot speed, the object
# supply and the allocation (learning rule of P1, or a fixed P1) vary per run; pipelines/adaptation.py
# builds those runs from this file:
#     python -m pipelines.adaptation run --store outputs/store     (or: make adaptation)
defaults:
  - set1
  - _self_

experiment: adaptation
timing:
  duration: 900.0       # 5 x Table III's 180 s
record:
  every: 10.0           # P1 every 10 s: enough to see how long adaptation takes
