"""``python -m pipelines.changing``: the command line of the changing environments study (``pipelines.studies.changing.cli``), kept at its documented path."""
if __name__ == "__main__":
    from pipelines.studies.changing.cli import main

    raise SystemExit(main())
