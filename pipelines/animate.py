"""``python -m pipelines.animate``: the command line of the animation of a stored run (``pipelines.studies.animation``), kept at its documented path."""
if __name__ == "__main__":
    from pipelines.studies.animation import main

    raise SystemExit(main())
