"""Per-layer parameters and the run state of a batch of layers.

Both are frozen dataclasses of tensors whose leading dimension is the batch B, so a
state can be saved (``torch.save(dataclasses.asdict(state))``) and a run resumed from it.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch

from ..base import rules

# the per-layer parameters, in the order Layers.of checks them ([model] and [sweep] keys)
RULES = {r.name: r for r in (rules.MU, rules.TAU, rules.CS)}


@dataclass(frozen=True)
class Layers:
    """Physical parameters of each layer (SPEC §1), shape (B,) each.

    Attributes:
        mu: shear / bulk modulus ratio mu-hat, > 0.
        tau: Kelvin relaxation time tau-hat, >= 0 (0: quasi-static).
        Cs: bottom friction threshold Cs-hat, > 0 (inf: sticky bottom, no slip).
    """

    mu: torch.Tensor
    tau: torch.Tensor
    Cs: torch.Tensor

    @staticmethod
    def of(mu, tau, Cs, dtype: torch.dtype = torch.float64) -> "Layers":
        """Broadcast scalars or sequences to (B,) tensors and check their ranges."""
        mu, tau, Cs = (torch.atleast_1d(torch.as_tensor(v, dtype=dtype)) for v in (mu, tau, Cs))
        mu, tau, Cs = torch.broadcast_tensors(mu, tau, Cs)
        for name, v in (("mu", mu), ("tau", tau), ("Cs", Cs)):
            for x in v.tolist():       # the first offending layer's value is named
                RULES[name].check(x)
        return Layers(mu.contiguous(), tau.contiguous(), Cs.contiguous())

    @property
    def batch(self) -> int:
        return int(self.mu.shape[0])


@dataclass(frozen=True)
class State:
    """Dynamic state of B layers on a lattice of N sites and M triangles.

    Attributes:
        C: (B,) shrinking rate reached (== time, SPEC §1).
        u, w: (B, N, 2) true displacement and true slip.
        U, W: (B, N, 2) instantaneous equilibrium displacement and slip.
        dUdC: (B, N, 2) slope of U over the last accepted step (initial-guess extrapolation).
        e1: (B, M) energy density of each triangle at C, from u.
        alive: (B, M) bool, unbroken triangles.
        dt: (B,) next trial step.
        cascade: (B,) bool, a quasi-static (tau = 0) layer re-solving at fixed C after a removal.
        broke: (B,) bool, the last accepted step removed a triangle.
        next_target: (B,) int64 index of the next C target (snapshots, then C_end).
        steps: (B,) int64 accepted steps.
        rejected: (B,) int64 trials rejected since the last accepted step.
        first_break: (B,) C of the first removal (nan: none yet).
        failed: (B,) bool, the layer stopped on an error (CG did not converge).
        broke_step: (B, M) int64, the accepted step at which each triangle was removed
            (-1: alive). At most one triangle breaks per step, so it orders the removals:
            a continued run replays them to rebuild the shrink load and the factors
            bit for bit (stepping._Relaxation).
        factor_base: (B,) int64, removals folded into the layer's last refactored K (0: the
            unbroken K); the removals after it are the factor's low-rank / downdate history.
        guess: (B,) bool, the next trial tests its extrapolated U before solving (``run.solve =
            "direct"``; CG always does): set where the last accepted trial kept its guess and
            removed nothing, on the first step and every Tuning.guess_every steps (torchcrack.loop.settings), so a
            layer that just broke, or whose last test failed (it slips), skips that product with K.
    """

    C: torch.Tensor
    u: torch.Tensor
    w: torch.Tensor
    U: torch.Tensor
    W: torch.Tensor
    dUdC: torch.Tensor
    e1: torch.Tensor
    alive: torch.Tensor
    dt: torch.Tensor
    cascade: torch.Tensor
    broke: torch.Tensor
    next_target: torch.Tensor
    steps: torch.Tensor
    rejected: torch.Tensor
    first_break: torch.Tensor
    failed: torch.Tensor
    broke_step: torch.Tensor
    factor_base: torch.Tensor
    guess: torch.Tensor

    @staticmethod
    def initial(batch: int, n_sites: int, n_triangles: int, dt: float,
                dtype: torch.dtype = torch.float64) -> "State":
        """Undeformed layers at C = 0, nothing broken or slipped."""
        z = torch.zeros(batch, n_sites, 2, dtype=dtype)
        i0 = torch.zeros(batch, dtype=torch.int64)
        return State(C=torch.zeros(batch, dtype=dtype), u=z, w=z.clone(), U=z.clone(), W=z.clone(),
                     dUdC=z.clone(), e1=torch.zeros(batch, n_triangles, dtype=dtype),
                     alive=torch.ones(batch, n_triangles, dtype=torch.bool),
                     dt=torch.full((batch,), dt, dtype=dtype),
                     cascade=torch.zeros(batch, dtype=torch.bool),
                     broke=torch.zeros(batch, dtype=torch.bool), next_target=i0,
                     steps=i0.clone(), rejected=i0.clone(),
                     first_break=torch.full((batch,), float("nan"), dtype=dtype),
                     failed=torch.zeros(batch, dtype=torch.bool),
                     broke_step=torch.full((batch, n_triangles), -1, dtype=torch.int64),
                     factor_base=i0.clone(), guess=torch.ones(batch, dtype=torch.bool))

    def set(self, **changes) -> "State":
        return dataclasses.replace(self, **changes)

    @property
    def n_broken(self) -> torch.Tensor:
        """(B,) int64 broken triangles."""
        return (~self.alive).sum(-1)

    def select(self, keep: torch.Tensor, new: "State") -> "State":
        """Per layer: fields of ``new`` where keep (B,) is True, else of self (``new`` itself where
        every layer takes it, self where none does: the same values, without a pass over the fields)."""
        if bool(keep.all()):
            return new
        if not bool(keep.any()):
            return self
        out = {}
        for f in dataclasses.fields(self):
            a, b = getattr(self, f.name), getattr(new, f.name)
            if a is b:          # a field the pass did not replace (failed, factor_base, ...)
                out[f.name] = a
                continue
            k = keep.reshape(-1, *([1] * (a.dim() - 1)))
            out[f.name] = torch.where(k, b, a)
        return State(**out)
