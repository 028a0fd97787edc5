"""``python -m pipelines.tuning <out>/tune/<name>``: the figure of a tuning (``pipelines.studies.tuning``)."""
if __name__ == "__main__":
    from pipelines.studies.tuning import main

    raise SystemExit(main())
