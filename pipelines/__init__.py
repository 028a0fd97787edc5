"""Analysis pipelines: the paper's figures, statistics and verdicts from the results store.

One module per question, each a pure ``load -> summarise -> plot`` chain over pandas DataFrames
read through ``forage.store`` (the simulator is never imported): ``environment`` (Figure 1),
``allocation`` (Figures 2, 4-6), ``foragers`` (Figures 3, 7), ``preference`` (Figure 8),
``dynamics`` and ``streaks`` (beyond the paper). ``python -m pipelines`` runs them all; see
docs/analysis.md for the rules, the statistical methods and the verdict thresholds.
"""
