"""Analysis pipelines: the paper's figures, statistics and verdicts from the results store.

Layers, each a subpackage importing only those below it (tests/test_layers.py checks it, and
that no module imports a higher layer, no study another study or the report's internals, and
that there is no cycle). Of forage, a layer imports only the modules ``FORAGE_MODULES`` names for
it or a layer below: every layer the store (``forage.store``, its package interface), the config
(``forage.config``: its dataclasses and ConfigError), the learning rules (``forage.rules``),
the per-run measures the tuner uses too (``forage.measures``) and Hydra composition
(``forage.composition``); the studies also ``forage.runs``, to run their
designs. tests/test_layers.py checks the imports as written (``ast``, an import inside a function
included). At run time composing a config (``forage.composition.compose``) makes Hydra import
its plugins, forage's launcher plugin among them, and through it ``forage.launcher`` and the
simulator; importing any module of pipelines loads neither (tests/test_pipelines.py).

- ``base``: reading the store (``load``: an experiment, its cells, the run-status check;
  ``events``: the event definitions), output paths (``paths``), figures (``plotting``: the house
  style and the one ``save``), text (``text``: the number format, the Markdown table), files
  (``files``: atomic writes, plain JSON), dotted keys of nested dicts (``nested``), Hydra
  composition of an experiment (``compose``) and the shared command line (``cli``).
- ``stats``: the statistics, one module per family: ``bimodality``, ``goodness_of_fit``,
  ``poisson_binomial``, ``agreement``, ``rule_replay``, ``streak_lengths``, ``bootstrap``,
  ``pvalues``, ``sensitivity_indices``; numpy only, every draw from a Generator passed in.
- ``analyses``: one module per question asked of one experiment, ``load -> summarise -> plot``:
  ``classify`` (the paper's forager and preference rules), ``environment`` (Figure 1),
  ``allocation`` (Figures 2, 4-6), ``foragers`` (Figures 3, 7), ``preference`` (Figure 8),
  ``dynamics``, ``streaks``, ``intervals``, ``independent`` (beyond the paper) and
  ``efficiency`` (items per robot-second out, for the studies).
- ``report``: ``summary`` (the numbers of an experiment, its tables), ``figures``, ``verdicts``
  (the paper's claims judged; the one report module a study may use), ``page`` (the report,
  HTML and Markdown) and ``check`` (every output present).
- ``studies``: beyond one experiment, each never importing another (but ``changing``, which builds
  on ``adaptation``'s results and draws its tunings with ``tuning``): ``regime`` (where the claims hold), ``baselines`` and ``adaptation``
  (does adaptation pay), ``changing`` (when the environment is unknown or changes),
  ``sensitivity_map``, ``drift``, ``animation``, ``tuning`` (the figure of a tuning of ``hydra/sweeper=tune``).

``python -m pipelines`` runs the analyses and the report (``__main__``); the studies keep their
documented commands ``python -m pipelines.regime`` (``.baselines``, ``.adaptation``, ``.changing``,
``.sensitivity``, ``.drift``, ``.animate``, ``.tuning``), thin shims here. docs/analysis.md gives the rules,
the statistical methods (each with its module) and the verdict thresholds.
"""

# The forage modules each layer may import (and each layer above it): see the docstring.
FORAGE_MODULES = {
    "base": ("forage.store", "forage.config", "forage.rules", "forage.measures", "forage.composition"),
    "stats": (),
    "analyses": (),
    "report": (),
    "studies": ("forage.runs",),
}
