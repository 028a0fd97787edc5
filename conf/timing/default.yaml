duration: 180.0     # Table III: experiment time (s)
search_time: 15.0   # Table III: searching time per trip (s)
dt: 0.1             # control step (s); P1 is a probability per control step
