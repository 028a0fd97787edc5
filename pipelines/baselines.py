"""``python -m pipelines.baselines``: the command line of the baselines study (``pipelines.studies.baselines``), kept at its documented path."""
if __name__ == "__main__":
    from pipelines.studies.baselines import main

    raise SystemExit(main())
