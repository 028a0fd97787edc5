"""Does adaptation pay when the environment is unknown or changes? (issue 29)."""
