"""Does adaptation pay when the environment is unknown or changes? (issue 29; ``python -m pipelines.changing``):
``generalist``, ``specialist``, ``objective`` (one setting per family tuned over cells; the rule tuned per cell),
``design`` (the changing environments' schedules, allocations, run configs), ``metrics`` (cumulative energy,
dynamic regret, recovery, gap closed, from the store), ``section`` (figures and the report section "When the
environment changes"), ``cli`` (run, analyse)."""
