"""Memory stays flat over a long sweep (issue 9): 200 layers in chunks of 8 in one process.

Before the fix, operator._scipy_views kept every CSR tensor ever multiplied alive (each
chunk's strain operator and stiffness matrices), ~4 MB per chunk on this lattice: 25
chunks grew the peak RSS by ~25 % over the first chunk's. Measured in a fresh process from
/proc/self/status (VmHWM: peak resident set)."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

SCRIPT = textwrap.dedent("""
    import json, sys
    from torchcrack.run import config, rundir

    def hwm():
        for line in open("/proc/self/status"):
            if line.startswith("VmHWM:"):
                return int(line.split()[1])

    text = '''
    [lattice]
    n = 40
    L = 10.0
    [run]
    C_end = 0.02
    dt_max = 0.005
    images = false
    batch_size = 8
    checkpoint_seconds = 600.0
    [sweep]
    Cs = [0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]
    seed = [%s]
    ''' % ", ".join(str(s) for s in range(25))
    open(sys.argv[1] + ".toml", "w").write(text)
    peaks = {}

    def progress(info):
        peaks.setdefault(info["chunks_done"], hwm())

    rundir.run(config.load(sys.argv[1] + ".toml"), sys.argv[1], progress=progress)
    print(json.dumps(dict(first=peaks[1], last=hwm(), chunks=max(peaks))))
""")


@pytest.mark.slow      # end to end, long: in .ci/run's slow phase (the default suite stays short)
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/status")
def test_peak_rss_of_200_layers_stays_within_10_percent_of_the_first_chunk(tmp_path):
    import json
    r = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path / "run")], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert got["chunks"] == 25
    assert got["last"] <= 1.10 * got["first"], got


RECORDER_SCRIPT = textwrap.dedent("""
    import math, sys, torch, warnings
    import torchcrack as tc

    class Null:
        def rows(self, table): pass
        def snapshot(self, member, data): pass

    def hwm():
        return next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM:"))

    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    lat = tc.make_lattice("random", 40, 4 * math.sqrt(2), 0.5, 0)
    before = hwm()
    tc.simulate(lat, tc.Layers.of(1.0, 0.01, [0.4, 0.48, 0.56, 0.64]), tc.Settings(C_end=float(sys.argv[2])),
                recorder=Null() if sys.argv[1] == "null" else None)
    print(hwm() - before)
""")


C_END = "3.0"


@pytest.mark.slow      # end to end, long: in .ci/run's slow phase (the default suite stays short)
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/status")
def test_in_memory_recorder_grows_the_peak_rss_as_little_as_keeping_nothing():
    # 4 layers at n = 40 to C = 3 (about 3,000 passes, 12,000 rows): keeping each pass's small
    # row arrays as handed over (before torchcrack.loop.recorder.Columns) added 75-156 MB to the peak
    # (five runs), against 35 MB for a recorder that keeps nothing (the loop's own working set);
    # rows copied into growing columns add 37-38 MB
    runs = {mode: subprocess.Popen([sys.executable, "-c", RECORDER_SCRIPT, mode, C_END], stdout=subprocess.PIPE,
                                   stderr=subprocess.PIPE, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
            for mode in ("default", "null")}      # two processes side by side: each peak is its own
    grow = {}
    for mode, p in runs.items():
        out, err = p.communicate(timeout=600)
        assert p.returncode == 0, err
        grow[mode] = int(out.strip().splitlines()[-1]) / 1024
    assert grow["default"] <= 1.25 * grow["null"] + 8, grow


SEEDS_SCRIPT = textwrap.dedent("""
    import json, sys
    from torchcrack.run import config, rundir
    seeds = int(sys.argv[2])
    text = '''
    [lattice]
    n = 12
    L = 6.0
    [run]
    C_end = 1.5
    dt_max = 0.005
    images = false
    snapshots = [1.2, 1.5]
    workers = 1
    [sweep]
    Cs = [0.3, 0.35, 0.4, 0.45, 0.5, 0.55, 0.6, 0.65]
    seed = [%s]
    ''' % ", ".join(str(s) for s in range(seeds))
    open(sys.argv[1] + ".toml", "w").write(text)
    rundir.run(config.load(sys.argv[1] + ".toml"), sys.argv[1])
    print(next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM:")))
""")


@pytest.mark.slow      # two runs of 104 and 200 layers: about 40 s
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/self/status")
def test_peak_rss_of_a_whole_run_is_flat_in_layers_and_lattice_seeds(tmp_path):
    """Issue 24 item 9: 200 layers over 25 lattice seeds peak within 10 % of 104 layers over 13,
    the dataset's finishing included (the series merged and converted as streams, the overview
    drawn from at most overview.MAX_TILES layers). Before, a sweep of 200 layers over 25 seeds
    peaked at 1.31x one of 16 layers over 2 (the finishing held every series row in memory and
    drew a tile per layer)."""
    peaks = []
    for seeds in (13, 25):
        r = subprocess.run([sys.executable, "-c", SEEDS_SCRIPT, str(tmp_path / f"run{seeds}"), str(seeds)],
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr
        peaks.append(int(r.stdout.strip().splitlines()[-1]))
    assert peaks[1] <= 1.10 * peaks[0], peaks
