"""The report of the paper's experiments: ``summary`` (numbers and tables), ``figures``,
``verdicts``, ``power`` (the power beside every verdict), ``page`` (HTML and Markdown) and
``check`` (every output present)."""
