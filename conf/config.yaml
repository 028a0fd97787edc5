# Primary config of forage. Groups mirror the code (forage/config.py); an experiment file in
# experiment/ overlays the paper's tables: python -m forage +experiment=set1
defaults:
  - forage_schema
  - algorithm: original
  - arena: square
  - swarm: default
  - supply: respawn
  - nest: default
  - timing: default
  - robot: default
  - override hydra/launcher: forage
  - override hydra/sweeper: forage   # validates a sweep composing once per group of seeds
  - _self_

experiment: default
seed: 0
record:
  every: 1.0        # seconds between trajectory samples
store:
  root: outputs/store   # relative to where the command is run

hydra:
  job:
    name: forage
    chdir: false
  run:
    dir: outputs/hydra/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: outputs/hydra/multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
