"""heedful: run a perception module only when the information it adds is worth its cost."""

__version__ = "0.1.0"
