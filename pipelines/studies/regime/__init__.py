"""The regime study (``python -m pipelines.regime``): ``design`` (the cells and their runs),
``table`` (the cells table: statistics and verdicts per cell and read-out), ``section`` (maps,
indices, sentences: the report section "Where the paper's claims hold"), ``cli`` (run, analyse)."""
