"""The package version (one place; the wheel metadata and the caches read it)."""

__version__ = "0.1.0"
