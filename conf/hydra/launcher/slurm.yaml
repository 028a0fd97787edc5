# forage on a SLURM cluster through submitit (hydra-submitit-launcher; pip install -e '.[launchers]').
#     python -m forage +experiment=set2 -m 'seed=range(100)' hydra/launcher=slurm \
#         store.root=/shared/forage/store hydra.sweep.dir=/shared/forage/sweeps/set2 \
#         hydra.launcher.partition=<partition>
# One array job per sweep, one SLURM task per job of the sweep (one trial each: no batching by
# seed, see docs/launchers.md for batching on a cluster). store.root and hydra.sweep.dir must be
# on a filesystem every node sees (docs/launchers.md explains why concurrent jobs are safe).
# Any field of submitit_slurm can be overridden: hydra.launcher.<field>=<value>.
defaults:
  - submitit_slurm

timeout_min: 30        # a Set II trial (300 s simulated) takes a few seconds of CPU
cpus_per_task: 1       # forage's step loop is single-threaded numpy
mem_gb: 2
tasks_per_node: 1
array_parallelism: 64  # at most this many tasks of the array at once
max_num_timeout: 0     # no automatic resubmission: rerun the sweep, complete runs are skipped
setup: []              # shell lines before the job starts, e.g. ["source /shared/forage/.venv/bin/activate"]
