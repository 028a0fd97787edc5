# Labella et al.'s algorithm: P1 adapted by the Variable Delta Rule (paper Sec. IV-A, Algorithm 1).
name: original
leave:
  p_initial: 0.04
  p_min: 0.002
  p_max: 0.08
  delta: 0.0003
