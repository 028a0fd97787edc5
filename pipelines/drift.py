"""``python -m pipelines.drift``: the command line of the drift overlay (``pipelines.studies.drift``), kept at its documented path."""
if __name__ == "__main__":
    from pipelines.studies.drift import main

    raise SystemExit(main())
