# The nest's energy (beyond the paper, which has none; Krieger & Billeter 2000; docs/model.md
# sec. 6): E(t) = energy_initial + energy_per_item x deliveries - cost_resting x robot-seconds in
# the nest - cost_out x robot-seconds out. Recorded in every run (store table `nest`); only
# algorithm=threshold lets it steer the robots.
energy_initial: 10.0   # energy units (one delivered object: energy_per_item)
energy_per_item: 1.0
cost_resting: 0.005    # per robot-second in the nest
cost_out: 0.02         # per robot-second out (searching or returning)
