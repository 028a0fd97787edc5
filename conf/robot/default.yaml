# Not in the paper: an e-puck-sized robot (docs/model.md).
radius: 0.035        # m
speed: 0.1           # m/s
heading_noise: 0.15  # rad, half-width of the uniform heading perturbation per step
clearance: 0.01      # m added to body radii before two bodies count as touching
