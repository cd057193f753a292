"""The paper's one-dimensional model (Secs. II-III): closed forms and a spring chain."""
