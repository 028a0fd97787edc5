# Object supply beyond the paper (docs/model.md sec. 1): objects of each type appear at random free
# places as a Poisson process of `rate` objects per second per type while fewer than swarm.objects
# of that type lie on the floor; delivered objects do not reappear.
#     python -m forage +experiment=set1 supply=rate supply.rate=0.1
name: rate
rate: 0.1       # objects per second per type: one value or [type 1, type 2]
initial: null   # objects per type on the floor at the start: one count or [t1, t2]; null: swarm.objects
