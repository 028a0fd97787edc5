# Circular arena of about the same floor area as the 3 m square (metres).
shape: circle
side: null
radius: 1.7
nest_radius: 0.3
