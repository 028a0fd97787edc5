# Object supply of the paper (Sec. III-A): a delivered object reappears at once at a random free
# place, so the floor always holds swarm.objects of each type (docs/model.md sec. 1).
name: respawn
rate: null      # rate and initial apply to supply=rate only
initial: null
