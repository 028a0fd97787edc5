# The paper's modification (Sec. IV-B, Algorithm 2): on leaving, a robot is assigned an object
# type k with probability P_obj-k / (P_obj-1 + P_obj-2); P_obj-k follows the VDR per type.
name: modified
assign: proportional  # type assignment: proportional (P_obj-k / sum, the paper's) or uniform (a fair coin)
leave:
  p_initial: 0.04
  p_min: 0.002
  p_max: 0.08
  delta: 0.0015
  rule: vdr         # learning rule of P1: vdr (Algorithm 1), constant, fixed, or package.module:function
  schedule: null    # docs/model.md sec. 7 (rule=fixed only): [[t, p1], ...], P1 of every robot from time t on
pickup:
  p_initial: 0.075  # one value for both types, or [type1, type2]
  p_min: 0.002
  p_max: 0.15
  delta: 0.0025
  update: attempt   # attempt: at each pick-up attempt; trip: once per trip at its end
  rule: vdr         # learning rule of P_obj-k (Algorithm 2: vdr), as leave.rule
