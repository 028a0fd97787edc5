# @package _global_
# Experiment Set II: the modified algorithm (paper Sec. III-A-2, Tables V-IX).
defaults:
  - override /algorithm: modified

experiment: set2
swarm:
  robots: 15            # Table V
  objects: [30, 35]     # Table V
  capability: [0.0, 1.0]  # Table VI
timing:
  duration: 300.0       # Table VII
  search_time: 25.0     # Table VII
algorithm:
  leave:                # Table VIII
    p_max: 0.08
    p_min: 0.002
    p_initial: 0.04
    delta: 0.0015
  pickup:               # Table IX (same for both types)
    p_max: 0.15
    p_min: 0.002
    p_initial: 0.075
    delta: 0.0025
