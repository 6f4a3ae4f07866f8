"""The version of startrack (the one place it is set; pyproject.toml reads it from here)."""

__all__ = ["__version__"]

__version__ = "0.1.0"
