"""Command-line entry points; each module is one command, `main.py` the `ascsw` umbrella."""
