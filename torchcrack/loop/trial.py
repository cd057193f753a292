"""The arithmetic of a trial step that the loop (:mod:`torchcrack.loop.stepping`) and the calm chain
(:mod:`torchcrack.loop.ahead`) share, written once for torch tensors and numpy arrays alike
(:mod:`torchcrack.base.arrays`): the extrapolated guess of U and its slope, dt's growth, and the
series row of a step. The relaxation (:func:`torchcrack.model.relaxation.relax`), the slip projection
(:mod:`torchcrack.model.slip`), the right-hand side (:func:`torchcrack.model.operator.rhs_of`), e1
and the candidates (:mod:`torchcrack.model.energy`, :mod:`torchcrack.model.breaking`) are the model's
own functions, called by both. Shapes are the caller's: every operand comes broadcast per layer.
"""
from __future__ import annotations

from ..base.arrays import lib
from .recorder import SERIES_COLUMNS


def extrapolate(U, dUdC, dt):
    """The guess of the next U: U + dt dU/dC."""
    return U + dt * dUdC


def slope(U_new, U, dt):
    """dU/dC over a step: (U_new - U) / dt."""
    return (U_new - U) / dt


def grow(dt, growth: float, cap):
    """dt after an accepted step: min(dt growth, cap)."""
    return lib(dt).minimum(dt * growth, cap)


def rows(**columns) -> dict:
    """A series table (SERIES_COLUMNS, numpy arrays of one length) from its columns, in file order."""
    return {k: columns[k] for k in SERIES_COLUMNS}
