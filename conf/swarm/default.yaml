robots: 15            # Table I
objects: [30, 35]     # Table I: objects of type 1 (green), type 2 (red)
capability: [0.0, 1.0]  # Table II: per-robot, per-type pick-up probability, uniform in this range
object_radius: 0.025  # metres (not in the paper)
# docs/model.md sec. 7: a group that changes: [[t, n], ...], the first at t = 0, n robots of the pool
# `robots` active from time t on (fewer: robots fail at random; more: new robots join), e.g.
# 'swarm.schedule=[[0,15],[900,40]]' swarm.robots=40
schedule: null
