"""SIGTERM to the driver and Ctrl-C (SIGINT to the whole process group) checkpoint the
segments in flight, on every executor, and the resumed run is the uninterrupted one (issue 9).

No timing: segments are a fixed 40 passes (TORCHCRACK_SEGMENT_PASSES) and every process
that runs segments holds at its 61st pass, segment 2 pass 20 (TORCHCRACK_HOLD), until the
stop token is set; the test signals once every running segment is held. The checkpoint
left must be that segment's, a later state than the finished segment 1's.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
import torch

from torchcrack.run import runstatus
from resume_sweep import SWEEP, _files  # noqa: F401  (the uninterrupted run: conftest.sweep)

CASES = [                        # executor, workers, signal; all in the slow phase (each is a whole sweep signalled)
    pytest.param("local", 1, "term", marks=pytest.mark.slow),
    pytest.param("local", 1, "int", marks=pytest.mark.slow),
    pytest.param("local", 2, "term", marks=pytest.mark.slow),
    pytest.param("local", 2, "int", marks=pytest.mark.slow),
    pytest.param("dask", 2, "term", marks=pytest.mark.slow),
    pytest.param("dask", 2, "int", marks=pytest.mark.slow),   # failed before: the workers died of the SIGINT
    # SIGTERM to the whole group (some batch systems' cancel): the pool's processes die with their
    # segments, which are not run again on new processes; their last checkpoints (segment 1) stand
    pytest.param("local", 2, "term-group", marks=pytest.mark.slow),
]


def _without_how(files: dict) -> dict:
    files = dict(files)
    for name in ("config.toml", "dataset/config.toml"):       # these differ in workers, executor
        files.pop(name, None)
    return files


def _env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("TORCHCRACK_FAULT")}
    env.pop("TORCHCRACK_HOLD", None)
    return dict(env, TORCHCRACK_SEGMENT_PASSES="40", **extra)


def _steps(path) -> tuple[int, torch.Tensor]:
    ck = torch.load(path, weights_only=True)          # the file itself, not load()'s .prev fallback
    assert not ck["done"], path
    return ck["segment"], ck["state"]["steps"]


@pytest.mark.parametrize("executor, workers, how", CASES)
def test_a_signal_checkpoints_the_segments_in_flight(sweep, tmp_path, executor, workers, how):
    if executor == "dask":
        pytest.importorskip("distributed")
    root, whole = sweep
    cfg = tmp_path / "c.toml"
    cfg.write_text(SWEEP.replace("batch_size = 3", f'batch_size = 3\nworkers = {workers}\nexecutor = "{executor}"'))
    out, held = tmp_path / "run", tmp_path / "held"
    held.mkdir()
    # its own session: the process group is the run's (driver, pool or cluster processes) alone
    p = subprocess.Popen([sys.executable, "-m", "torchcrack", "run", str(cfg), "--out", str(out), "--quiet"],
                         env=_env(TORCHCRACK_HOLD=f"pass:61:{held}"), stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 240
        while len(list(held.iterdir())) < workers and p.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert len(list(held.iterdir())) == workers, f"segments not held: {p.poll()}"
        chunks = [f"chunk{k:03d}.pt" for k in range(workers)]     # the chunks in flight
        before = {c: _steps(out / "checkpoints" / c) for c in chunks}
        assert all(seg == 1 for seg, _ in before.values())
        if how == "term":
            p.send_signal(signal.SIGTERM)
        elif how == "term-group":
            os.killpg(p.pid, signal.SIGTERM)
        else:
            os.killpg(p.pid, signal.SIGINT)                    # as Ctrl-C in a terminal
        _, err = p.communicate(timeout=120)
    finally:
        try:
            os.killpg(p.pid, signal.SIGKILL)                   # whatever is left of the run's group
        except ProcessLookupError:
            pass
        p.communicate()
    term = how.startswith("term")
    assert p.returncode == (128 + signal.SIGTERM if term else 130), err
    assert ("terminated" if term else "interrupted") in err
    st = runstatus.read(out)
    assert st.state == "interrupted" and st.chunks_done == 0 and not (out / "run.lock").exists()
    for c in chunks:                       # the held segment's checkpoint: later than segment 1's
        seg, steps = _steps(out / "checkpoints" / c)
        if how == "term-group":            # its process died with it: segment 1 stands
            assert seg == 1 and (steps == before[c][1]).all(), (c, seg, steps, before[c])
            continue
        assert seg == 2 and (steps > before[c][1]).all(), (c, seg, steps, before[c])
        assert _steps(out / "checkpoints" / (c + ".prev"))[0] == 1
    r = subprocess.Popen([sys.executable, "-m", "torchcrack", "run", "--resume", str(out), "--quiet"],
                         env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    try:
        _, err = r.communicate(timeout=300)
    finally:                               # a hung resume must not leave its cluster behind
        try:
            os.killpg(r.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        r.communicate()
    assert r.returncode == 0, err
    assert _without_how(_files(out)) == _without_how(_files(whole))
