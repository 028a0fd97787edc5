# The paper's modification (Sec. IV-B, Algorithm 2): on leaving, a robot is assigned an object
# type k with probability P_obj-k / (P_obj-1 + P_obj-2); P_obj-k follows the VDR per type.
name: modified
leave:
  p_initial: 0.04
  p_min: 0.002
  p_max: 0.08
  delta: 0.0015
pickup:
  p_initial: 0.075  # one value for both types, or [type1, type2]
  p_min: 0.002
  p_max: 0.15
  delta: 0.0025
  update: attempt   # attempt: at each pick-up attempt; trip: once per trip at its end
