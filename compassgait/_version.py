"""The package version (a leaf module: nothing inside the package imports ``compassgait``)."""

__version__ = "0.1.0"
