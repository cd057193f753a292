"""Benchmarks of the numerical settings: ``torchcrack bench accuracy|speed``.

- :mod:`torchcrack.bench.accuracy`: each knob of :class:`torchcrack.Settings` (and the
  lattice knobs n, site_area) against a tightly converged reference run: cost and error.
- :mod:`torchcrack.bench.speed`: time per accepted layer-step against batch size and
  lattice size, beside scipy baselines one layer at a time.

Each module provides ``run(out_dir, *, quick=False, progress=True) -> dict`` (a small
summary; the CLI prints it) and writes its tables atomically into ``out_dir``. Two scripts run by
their path for side-by-side checks against another checkout: ``passes.py`` (the loop's calm and
cracking windows) and ``identity.py`` (every output of eight scenes, bit for bit).
"""
