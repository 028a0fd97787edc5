"""The report of the paper's experiments: ``summary`` (numbers and tables), ``figures``,
``verdicts``, ``page`` (HTML and Markdown) and ``check`` (every output present)."""
