"""The base layer: reading the store, output paths, plotting, text and files, nested dicts,
composing an experiment's config, the shared command line. Imports no other layer."""
