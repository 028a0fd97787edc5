# Square arena centred on the origin, circular nest at the centre (metres; docs/model.md).
shape: square
side: 3.0
radius: null
nest_radius: 0.3
