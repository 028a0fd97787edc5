"""The statistics of the analysis, one module per family: pure functions on numpy arrays, no
pandas (apart from ``sensitivity_indices.table``), no I/O.

- ``bimodality``: Sarle's coefficient, Hartigan's dip test (raw, jittered), bound counts, the range guard;
- ``goodness_of_fit``: pooled bins, Pearson, the Monte-Carlo binomial goodness of fit, dispersion;
- ``equivalence``: the equivalence test of the dispersion index to the binomial's (TOST within a margin), its margin;
- ``poisson_binomial``: the logistic fit of forager status and the Poisson-binomial null;
- ``agreement``: confusion tables, accuracy, Cohen's kappa and its permutation p, Spearman;
- ``rule_replay``: the learning rules (``forage.rules``) replayed: finals, streaks needed, independent robots;
- ``streak_lengths``: longest streaks and the probability of a streak of k (the streak arithmetic);
- ``bootstrap``: run-level percentile bootstrap intervals;
- ``pvalues``: Monte-Carlo and empirical p-values, Holm's adjustment, ``ALPHA``;
- ``sensitivity_indices``: first-order sensitivity indices from a given design (and SALib's RBD-FAST).

Every random draw comes from a ``numpy.random.Generator`` passed in by the caller, so a
summary computed twice from the same store is the same, bit for bit. Shapes are given in the
docstrings: R runs, N robots per run, M = R * N robots in all, B Monte-Carlo replicates.
docs/analysis.md states the methods.
"""
