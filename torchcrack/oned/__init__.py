"""The paper's one-dimensional model (Secs. II-III): closed forms and a spring chain.

- `theory`: the closed forms of SPEC section 6 (numpy/torch in, same out).
- `chain`: the batched, event-driven quasi-static spring chain of eq. `descrete 1d energy`.
- `report`: `write_report(out_dir)`, the `torchcrack theory1d` figures and table.
"""
from . import chain, report, theory  # noqa: F401

__all__ = ["chain", "theory", "report"]
