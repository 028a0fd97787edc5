robots: 15            # Table I
objects: [30, 35]     # Table I: objects of type 1 (green), type 2 (red)
capability: [0.0, 1.0]  # Table II: per-robot, per-type pick-up probability, uniform in this range
object_radius: 0.025  # metres (not in the paper)
