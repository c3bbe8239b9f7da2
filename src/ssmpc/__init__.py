"""ssmpc: motion compensation with soft laser manipulators using data-driven surrogate models."""

__version__ = "0.1.0"
