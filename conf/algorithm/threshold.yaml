# Response thresholds on the nest's energy (beyond the paper; docs/model.md sec. 6). No P1: a
# resting robot leaves when its leave policy responds to the nest's energy deficit
# s = max(0, nest.energy_initial - E), a stimulus its whole trial shares.
#     python -m forage +experiment=set1 algorithm=threshold -m 'seed=range(20)'
name: threshold
threshold:
  response: step      # step (Krieger & Billeter 2000: leave while s > theta), sigmoid (Theraulaz
                      # et al. 1998: leave with probability s^n / (s^n + theta^n) per control step),
                      # or a user's leave policy, package.module:function (docs/extending.md)
  range: [0.0, 4.0]   # each robot's threshold theta, uniform in this range (energy deficit)
  steepness: 2.0      # n of the sigmoid response
  learn: false        # true: theta falls by xi per second out, rises by phi per second resting
  xi: 0.1             # energy per second
  phi: 0.05
  bounds: null        # [low, high] of the learnt theta; null: the range
