"""``python -m pipelines.regime``: the command line of the regime study (``pipelines.studies.regime.cli``), kept at its documented path."""
if __name__ == "__main__":
    from pipelines.studies.regime.cli import main

    raise SystemExit(main())
