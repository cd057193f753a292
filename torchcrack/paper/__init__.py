"""The paper's figures and numbers: the figure table and its runs (figures), the crack-speed measurement, the
2D theory of §3 of the spec.
"""
