"""The 2x2x2 sweep of the resume and signal tests and how their outputs are compared."""
from __future__ import annotations

from pathlib import Path

# a 2x2x2 sweep, chunks of 3 (3 + 3 + 2 layers), short segments so that a kill lands mid-chunk
SWEEP = """
[lattice]
n = 10
L = 10.0
[run]
C_end = 1.3
dt_max = 0.005
snapshots = [1.15, 1.3]
batch_size = 3
checkpoint_seconds = 0.3
[sweep]
mu = [1.0, 0.3]
tau = [0.01, 0.05]
Cs = [0.5, 0.3]
"""


def _files(out: Path) -> dict[str, bytes]:
    """Every output file but the manifest (times, pids, resumes); the dataset card less its
    provenance lines (time to generate, hardware: like the manifest)."""
    import re
    files = {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*"))
             if p.is_file() and p.name != "manifest.json"}
    if "dataset/README.md" in files:
        files["dataset/README.md"] = re.sub(rb"<!-- provenance -->.*<!-- /provenance -->", b"",
                                            files["dataset/README.md"], flags=re.S)
    return files
