"""``python -m pipelines.adaptation``: the command line of the adaptation study (``pipelines.studies.adaptation.cli``), kept at its documented path."""
if __name__ == "__main__":
    from pipelines.studies.adaptation.cli import main

    raise SystemExit(main())
