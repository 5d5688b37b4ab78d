"""The ``finger`` command-line interface."""
