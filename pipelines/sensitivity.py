"""``python -m pipelines.sensitivity``: the command line of the sensitivity map (``pipelines.studies.sensitivity_map``), kept at its documented path."""
if __name__ == "__main__":
    from pipelines.studies.sensitivity_map import main

    raise SystemExit(main())
