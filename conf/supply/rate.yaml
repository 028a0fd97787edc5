# Object supply beyond the paper (docs/model.md sec. 1): objects of each type appear at random free
# places as a Poisson process of `rate` objects per second per type while fewer than swarm.objects
# of that type lie on the floor; delivered objects do not reappear.
#     python -m forage +experiment=set1 supply=rate supply.rate=0.1
name: rate
rate: ${forage_unscheduled:0.1}   # objects per second per type: one value or [type 1, type 2] (0.1 unless scheduled)
initial: null   # objects per type on the floor at the start: one count or [t1, t2]; null: swarm.objects
# docs/model.md sec. 7: a supply that changes, in place of `rate`: [[t, rate], ...], the first at t = 0,
# the rate (one value or [t1, t2]) from time t on, e.g. 'supply.schedule=[[0,0.25],[600,0.01]]'
schedule: null
