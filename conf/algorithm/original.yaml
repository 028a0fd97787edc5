# Labella et al.'s algorithm: P1 adapted by the Variable Delta Rule (paper Sec. IV-A, Algorithm 1).
# No object types: algorithm.pickup stays null and algorithm.assign at its default (proportional);
# both apply only to the modified algorithm.
name: original
leave:
  p_initial: 0.04
  p_min: 0.002
  p_max: 0.08
  delta: 0.0003
  rule: vdr         # learning rule of P1: vdr (Algorithm 1), constant, fixed, or package.module:function
  schedule: null    # docs/model.md sec. 7 (rule=fixed only): [[t, p1], ...], P1 of every robot from time t on
