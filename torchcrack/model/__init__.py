"""The physics of SPEC §1-3: the random triangular lattice, the strain operator and the stiffness, the elastic energy
and its breaking threshold, the slip projection of the bottom springs, the Kelvin relaxation, and the per-layer
parameters and state. Tensors in, tensors out; batch first.
"""
