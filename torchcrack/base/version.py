"""The package version, in one place (torchcrack.__version__, the dataset card, bench reports)."""

__version__ = "0.1.0"
