"""torchcrack: batched PyTorch simulator of desiccation crack patterns.

Kitsunezaki, "Fracture patterns induced by desiccation in a thin layer",
Phys. Rev. E 60, 6449 (1999). See README.md for the model and the API.
"""
import warnings as _warnings

from .model.lattice import Lattice, make_lattice
from .model.state import Layers, State
from .loop.stepping import Failure, MemoryRecorder, Result, Settings, simulate
from .base.version import __version__
from .base.warnings import TorchcrackWarning
from . import _moved

_moved.install()

# torch marks sparse CSR as beta and warns on every construction; the operators here
# are built once per lattice and checked by the tests against a dense assembly
_warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta", category=UserWarning)
_warnings.filterwarnings("ignore", message="Sparse invariant checks are implicitly disabled",
                         category=UserWarning)

__all__ = ["Lattice", "make_lattice", "Layers", "State", "Settings", "simulate", "Result", "Failure",
           "MemoryRecorder", "TorchcrackWarning", "__version__"]
