"""The adaptation study (``python -m pipelines.adaptation``): ``design`` (cells, allocations, run
configs), ``gain`` (the efficiency table, the best fixed P1, the gains), ``section`` (figures and
the report section "When adaptation pays"), ``cli`` (run, analyse)."""
