"""One module per question the paper (or this reproduction) asks of one experiment: each a pure
``load -> summarise -> plot`` chain on an ``Experiment``. Imports ``base`` and ``stats`` only."""
