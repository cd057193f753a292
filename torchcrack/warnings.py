"""The package's warning class (:mod:`torchcrack.base.warnings`), at the path warning filters name:
``-W "ignore::torchcrack.warnings.TorchcrackWarning"``."""
from .base.warnings import TorchcrackWarning  # noqa: F401
