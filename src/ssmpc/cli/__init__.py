"""Command-line interface (``ssmpc``)."""
