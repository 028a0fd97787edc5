# @package _global_
# Experiment Set I: the original algorithm (paper Sec. III-A-1, Tables I-IV).
defaults:
  - override /algorithm: original

experiment: set1
swarm:
  robots: 15            # Table I
  objects: [30, 35]     # Table I
  capability: [0.0, 1.0]  # Table II
timing:
  duration: 180.0       # Table III
  search_time: 15.0     # Table III
algorithm:
  leave:                # Table IV
    p_max: 0.08
    p_min: 0.002
    p_initial: 0.04
    delta: 0.0003
