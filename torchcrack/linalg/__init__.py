"""Solving K U = b for every layer of a batch: batched conjugate gradients (cg), the preconditioners that keep a
factor of each layer's K current under removals (precond), and the sparse factor backends (solvers).
"""
