"""The package version, in a module of its own so that low-level modules (provenance)
can read it without importing the package's API."""

__version__ = "0.4.0"
