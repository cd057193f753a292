"""Runs that survive a kill: checkpoints, resume byte for byte, status, faults (issue 9)."""
from __future__ import annotations

import dataclasses
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

import torchcrack as tc
from torchcrack.run import checkpoint, config, rundir, runlock, runstatus
from torchcrack.linalg import solvers
from torchcrack.base import tables
from torchcrack.cli import main

from resume_sweep import SWEEP, _files  # noqa: E402  (the uninterrupted sweep: conftest.sweep)


def _cli(*args, fault: str | None = None, **kw):
    env = dict(os.environ)
    env.pop("TORCHCRACK_FAULT", None)
    # segments of a fixed number of passes: the kill points land mid-chunk on any machine
    env["TORCHCRACK_SEGMENT_PASSES"] = "40"
    if fault:
        env["TORCHCRACK_FAULT"] = fault
    return subprocess.Popen([sys.executable, "-m", "torchcrack", *args, "--quiet"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


@pytest.mark.parametrize("solver", [
    # cholespy's factor sits in the same Woodbury update as superlu's: its replay runs in the slow phase
    pytest.param(b, marks=[pytest.mark.skipif(not solvers.installed(b), reason=f"{b} not installed")]
                 + ([pytest.mark.slow] if b == "cholespy" else []))
    for b in ("superlu", "cholespy", "cholmod")])
@pytest.mark.parametrize("solve", ["direct", "cg"])
def test_simulate_stopped_and_continued_is_the_same_run(solver, solve):
    """Cut at arbitrary steps (mid-crack, after a refactor) and continued: equal field by field.

    Per backend: the Woodbury ones (superlu, cholespy) refactor, CHOLMOD replays its rank-3
    downdates and never refactors. The control: the same cut with the removal history wiped
    (the factors then rebuilt from the alive mask, as before this issue) drifts by rounding, so
    the replay is what holds."""
    lat = tc.make_lattice("random", n=10, L=10.0, seed=0)
    layers = tc.Layers.of([1.0, 0.3, 1.0], [0.01, 0.05, 0.0], [0.5, 0.3, 0.5])
    s = tc.Settings(C_end=1.6, dt_max=0.005, snapshots=(1.2,), refactor_iters=1, solver=solver, solve=solve)
    whole = tc.simulate(lat, layers, s)
    assert (whole.n_broken > 0).all()
    assert (whole.state.factor_base > 0).any() == (solver != "cholmod")
    from torchcrack.loop import stepping
    built = []
    real_init = stepping._Relaxation.__init__

    def counted(self, *a, **k):
        built.append(1)
        real_init(self, *a, **k)
    for cut, replay in ((240, True), (300, True), (300, False)):
        # before the pass after a layer's cut-th step (a pass may take many calm steps: torchcrack.loop.ahead)
        part = tc.simulate(lat, layers, s, stop=lambda st: bool((st.steps > cut).any()))
        assert "incomplete" in part.status and (part.state.n_broken > 0).any()
        assert part.handoff is not None and part.handoff.state is part.state
        stepping._Relaxation.__init__ = counted
        try:
            if replay:              # as in a fresh process: rebuilt from the removal history
                rest = tc.simulate(lat, layers, s, state=part.state)
            else:                   # the same process: the stopped call's relaxation is taken over
                rest = tc.simulate(lat, layers, s, state=part.state, handoff=part.handoff)
        finally:
            stepping._Relaxation.__init__ = real_init
        assert len(built) == (1 if replay else 0) and rest.handoff is None
        built.clear()
        for f in tc.State.__dataclass_fields__:
            a, b = getattr(rest.state, f), getattr(whole.state, f)
            assert torch.equal(a.nan_to_num(), b.nan_to_num()) if a.is_floating_point() else torch.equal(a, b), f
        tail = np.lexsort((whole.series["step"], whole.series["member"]))
        both = {k: np.concatenate([part.series[k], rest.series[k]]) for k in whole.series}
        order = np.lexsort((both["step"], both["member"]))
        for k in whole.series:
            assert np.array_equal(both[k][order], whole.series[k][tail]), k
    wiped = part.state.set(broke_step=torch.full_like(part.state.broke_step, -1))
    drift = tc.simulate(lat, layers, s, state=wiped)
    assert not torch.equal(drift.state.u, whole.state.u)


@pytest.mark.slow      # end to end, long: in .ci/run's slow phase (the default suite stays short)
def test_killed_four_times_then_resumed_is_byte_identical(sweep):
    """SIGKILL between a checkpoint's temp file and its rename, after a segment's rows but
    before its checkpoint, right after a chunk finished, and from outside at a random moment;
    each time status says interrupted, and the resumed run equals the uninterrupted one."""
    root, whole = sweep
    out = root / "killed"
    cfg = str(root / "c.toml")
    p = _cli("run", cfg, "--out", str(out), fault="checkpoint-rename:2")
    p.communicate(timeout=300)
    assert p.returncode == -signal.SIGKILL
    assert list((out / "checkpoints").glob(".chunk*.tmp")), "killed between the temp file and its rename"
    first = out / "checkpoints" / "chunk000.pt"          # the previous one stands, whole (not its .prev)
    assert first.exists() and not torch.load(first, weights_only=True)["done"]
    st = runstatus.read(out)
    assert st.state == "interrupted" and "gone" in st.reason and st.chunks_done == 0 and st.chunks == 3
    for fault in ("rows-written:2", "chunk-done:1"):
        p = _cli("run", "--resume", str(out), fault=fault)
        p.communicate(timeout=300)
        assert p.returncode == -signal.SIGKILL, fault
        assert runstatus.read(out).state == "interrupted"
    done_before = runstatus.read(out).chunks_done
    assert done_before >= 1
    # from outside, at a random moment of a resumed run (seeded, so a failure can be rerun)
    p = _cli("run", "--resume", str(out))
    deadline = time.monotonic() + 120
    while (runlock.read(out) or {}).get("pid") != p.pid and time.monotonic() < deadline:
        time.sleep(0.05)
    assert runstatus.read(out).state == "running"
    time.sleep(random.Random(9).uniform(0.2, 1.0))
    p.send_signal(signal.SIGKILL)
    p.communicate(timeout=60)
    after = runstatus.read(out).state
    assert after in ("interrupted", "complete")          # a fast machine may finish before the kill
    if after == "interrupted":
        p = _cli("run", "--resume", str(out))
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    assert runstatus.read(out).state == "complete"
    # either way (killed, or finished before the kill), the files are the uninterrupted run's
    a, b = _files(whole), _files(out)
    assert a.keys() == b.keys()
    for k in a:
        assert a[k] == b[k], k
    man = json.loads((out / "manifest.json").read_text())
    assert man["status"] == "complete" and len(man["resumes"]) == (4 if after == "interrupted" else 3)
    assert man["resumes"][0]["stale_lock"].startswith("writer pid")


@pytest.mark.slow
def test_killed_while_finishing_is_not_complete_and_resumes_byte_identical(sweep, tmp_path):
    """SIGKILL after the last chunk, before the dataset's tables and the last manifest are
    written: the directory must not say complete (it said so before the dataset was written),
    and a resume makes the uninterrupted run's files, with no temporary file left behind."""
    root, whole = sweep
    out = tmp_path / "killed"
    p = _cli("run", str(root / "c.toml"), "--out", str(out), fault="finishing:1")
    p.communicate(timeout=300)
    assert p.returncode == -signal.SIGKILL
    assert runstatus.read(out).state == "interrupted"
    # what a kill in the middle of an atomic write of a dataset row leaves (seen in CI)
    rows = out / "dataset" / ".rows"
    rows.mkdir(parents=True, exist_ok=True)
    (rows / ".000001.json.x1y2z3.tmp").write_text("{")
    p = _cli("run", "--resume", str(out))
    _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    assert runstatus.read(out).state == "complete"
    a, b = _files(whole), _files(out)
    assert a.keys() == b.keys() and all(a[k] == b[k] for k in a)


def test_resume_refuses_a_changed_config_and_a_live_writer_and_leaves_a_finished_run(sweep, tmp_path, capsys):
    root, whole = sweep
    cfg = str(root / "c.toml")
    assert main(["run", cfg, "--resume", str(whole), "--set", "run.C_end=1.4", "--quiet"]) == 2
    assert "[run] C_end = 1.4" in capsys.readouterr().err
    before = {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in whole.rglob("*") if p.is_file()}
    for argv in (["run", cfg, "--resume", str(whole)], ["run", "--resume", str(whole)],
                 ["run", cfg, "--out", str(whole), "--resume"]):
        assert main([*argv, "--quiet"]) == 0                # a requeue of a complete run: nothing to do
        assert capsys.readouterr().out.strip().endswith("complete already (8 layers); nothing to do")
    assert {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in whole.rglob("*") if p.is_file()} == before
    assert main(["run", cfg, "--out", str(whole), "--quiet"]) == 2       # without --resume: what to do instead
    assert "holds a finished run (complete); a finished run is never overwritten: choose a new --out" in \
        capsys.readouterr().err
    # a live writer: a lock of this very process, fresh heartbeat
    out = tmp_path / "live"
    out.mkdir()
    (out / "config.toml").write_text((whole / "config.toml").read_text())
    (out / "manifest.json").write_text(json.dumps(dict(status="running", layers=8)))
    lock = runlock.acquire(out)
    assert main(["run", "--resume", str(out), "--quiet"]) == 2
    assert "live writer" in capsys.readouterr().err
    assert runstatus.read(out).state == "running"
    lock.release()
    # a stale one on another host: too old a heartbeat
    (out / "run.lock").write_text(json.dumps(dict(pid=1, host="elsewhere", started=0.0, heartbeat=time.time() - 999)))
    assert runstatus.read(out).state == "interrupted" and "heartbeat" in runstatus.read(out).reason


def test_status_of_a_failed_layer(tmp_path, capsys):
    """A layer whose CG fails is marked failed with its reason while its chunk mates finish."""
    (tmp_path / "c.toml").write_text(SWEEP.replace("batch_size = 3", "batch_size = 8\npreconditioner = \"jacobi\"\n"
                                                   "cg_max_iter = 90").replace("C_end = 1.3", "C_end = 0.2")
                                     .replace("snapshots = [1.15, 1.3]", "snapshots = []")
                                     .replace("mu = [1.0, 0.3]", "mu = [1.0, 100.0]"))
    out = tmp_path / "run"
    assert main(["run", str(tmp_path / "c.toml"), "--out", str(out), "--quiet"]) == 1
    st = runstatus.read(out)
    assert st.state == "failed" and st.chunks_done == st.chunks == 1 and st.layers_done == 8
    assert st.failed and all("CG did not converge" in r for _, r in st.failed)
    # mu = 100 needs ~140 Jacobi iterations here, mu = 1 ~40: the stiff half fails, the rest completes
    assert sorted(m for m, _ in st.failed) == [4, 5, 6, 7]
    capsys.readouterr()
    assert main(["status", str(out)]) == 0
    assert capsys.readouterr().out.startswith("failed: chunks 1/1 done, layers 8/8 finished")


def test_full_disk_is_one_line_and_the_checkpoint_stays_usable(sweep, tmp_path, monkeypatch, capsys):
    """ENOSPC on a write: exit 1 with one line naming the directory; the run then resumes to the same outputs."""
    from torchcrack.base import faults
    root, whole = sweep
    out = tmp_path / "full"
    from torchcrack.run import runfiles
    real = runfiles.append_rows
    calls = [0]

    def full(*a):
        calls[0] += 1
        if calls[0] == 3:
            raise OSError(28, "No space left on device", str(a[0]))
        return real(*a)

    monkeypatch.setattr(runfiles, "append_rows", full)
    assert main(["run", str(root / "c.toml"), "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "No space left" in err and "--resume" in err
    assert runstatus.read(out).state == "interrupted"
    monkeypatch.setattr(runfiles, "append_rows", real)
    assert main(["run", "--resume", str(out), "--quiet"]) == 0
    a, b = _files(whole), _files(out)
    assert a == b
    assert faults._seen == {}


def test_checkpoint_keeps_the_previous_and_loads_weights_only(tmp_path):
    p = tmp_path / "c.pt"
    st = tc.State.initial(2, 5, 4, 1e-3)
    checkpoint.save(p, dict(state=checkpoint.state_dict(st), status=["incomplete"] * 2, n=1))
    checkpoint.save(p, dict(state=checkpoint.state_dict(st.set(C=st.C + 1)), status=["complete"] * 2, n=2))
    assert checkpoint.load(p)["n"] == 2 and checkpoint.load(checkpoint.previous_of(p))["n"] == 1
    assert torch.load(p, weights_only=True)["status"] == ["complete"] * 2
    p.write_bytes(p.read_bytes()[:50])                       # torn: the previous one is used
    back = checkpoint.load(p)
    assert back["n"] == 1 and torch.equal(checkpoint.state_from(back["state"]).broke_step, st.broke_step)


def test_torn_last_row_is_dropped(tmp_path):
    p = tmp_path / "t.csv"
    p.write_text("a,b,c\n1,2,3\n4,5")
    assert tables.read_rows(p, 3) == [["a", "b", "c"], ["1", "2", "3"]]
    assert tables.drop_torn_tail(p, 3) == 3 and p.read_text() == "a,b,c\n1,2,3\n"
    assert tables.drop_torn_tail(p, 3) == 0


def test_lock_is_exclusive_and_stale_when_its_pid_is_gone(tmp_path):
    a = runlock.acquire(tmp_path)
    with pytest.raises(runlock.LockedError, match="live writer"):
        runlock.acquire(tmp_path)
    a.release()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (tmp_path / "run.lock").write_text(json.dumps(dict(pid=dead.pid, host=runlock.host(), started=0,
                                                       heartbeat=time.time())))
    b = runlock.acquire(tmp_path)
    assert b.taken_over and f"pid {dead.pid}" in b.taken_over
    b.release()
    assert not (tmp_path / "run.lock").exists()


@pytest.mark.slow
def test_a_full_sweep_in_chunks_equals_one_batch(sweep, tmp_path, monkeypatch):
    """One chunk of 8 in segments of 40 passes on a pool of two processes gives the files of the
    chunks of 3, also when a pool process is SIGKILLed in its second segment (the pool is
    rebuilt, the segment run again from its checkpoint)."""
    root, whole = sweep
    monkeypatch.setenv("TORCHCRACK_FAULT", "segment:2")
    monkeypatch.setenv("TORCHCRACK_FAULT_ONCE", str(tmp_path / "killed-once"))
    # segments of a fixed pass count (inherited by the pool's processes): a second segment on any machine
    monkeypatch.setenv("TORCHCRACK_SEGMENT_PASSES", "40")
    base = config.load(root / "c.toml")
    import dataclasses
    other = dataclasses.replace(base, run=dataclasses.replace(base.run, batch_size=8, checkpoint_seconds=0.5,
                                                                 workers=2))
    out = rundir.run(other, tmp_path / "pool")
    assert (tmp_path / "killed-once").exists()
    a, b = _files(whole), _files(out)
    for name in ("config.toml", "dataset/config.toml"):     # the configs differ in batch_size, workers
        a.pop(name), b.pop(name)
    assert a == b


def test_auto_workers_rule():
    """workers = 0: one process per core (at most one per layer) from AUTO_MIN_WORK layer-site-C on, else 1."""
    from torchcrack.run.executor import AUTO_MIN_WORK, auto_workers
    assert auto_workers(16, 1880, 3.0, cores=2) == 2          # configs/dataset_small.toml
    assert auto_workers(16, 11600, 10.0, cores=8) == 8        # configs/sweep16.toml on 8 cores
    assert auto_workers(3, 11600, 10.0, cores=8) == 3         # no more processes than layers
    assert auto_workers(1, 11600, 10.0, cores=8) == 1
    assert auto_workers(8, 120, 1.3, cores=2) == 1            # a test sweep: the pool would cost more
    assert auto_workers(10, AUTO_MIN_WORK // 10, 1.0, cores=4) == 4
    assert auto_workers(10, AUTO_MIN_WORK // 10 - 1, 1.0, cores=4) == 1


def _interrupted_run(cfg, out, at: int = 3) -> None:
    """rundir.run of cfg into out, interrupted (KeyboardInterrupt) at its at-th progress report."""
    calls = [0]

    def interrupt(p):
        calls[0] += 1
        if calls[0] == at:
            raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        rundir.run(cfg, out, progress=interrupt)


def _assert_same_outputs_but_config(whole, out) -> None:
    """Every file of the two run directories equal, less their config.toml and the dataset's copy."""
    a, b = _files(whole), _files(out)
    for name in ("config.toml", "dataset/config.toml"):
        a.pop(name), b.pop(name)
    assert a == b


@pytest.mark.parametrize("key", ["workers", "batch_size"])
def test_automatic_chunking_is_resolved_once_and_a_resume_keeps_it(sweep, tmp_path, monkeypatch, key):
    """A run with workers = 0 (or batch_size = 0) records the value it resolved to (the chunks depend
    on it); a resume asking for auto where auto would now give another value (another machine) cuts
    the members as the run did and finishes with the uninterrupted run's files. (The executor is kept
    in this process, so that only the chunking follows the count.)"""
    from torchcrack.run import chunk, executor
    root, whole = sweep
    assert config.load(whole / "config.toml").run.workers == 1          # a small sweep: one process
    monkeypatch.setattr(executor, "make", lambda kind, workers=1, scheduler="": executor.InProcess())
    base = config.load(root / "c.toml")
    if key == "workers":     # 8 layers, batch_size = 3: 4 workers give 4 chunks of 2, 3 give 3, 3, 2
        auto, first, then = (executor, "auto_workers"), 4, 3
    else:                    # one worker: batch 2 gives 4 chunks, 3 gives 3
        base = dataclasses.replace(base, run=dataclasses.replace(base.run, batch_size=0, workers=1))
        auto, first, then = (chunk, "auto_batch"), 2, 3
    assert getattr(base.run, key) == 0
    monkeypatch.setattr(*auto, lambda *a, **k: first)
    out = tmp_path / "auto"
    _interrupted_run(base, out)
    assert getattr(config.load(out / "config.toml").run, key) == first
    assert runstatus.read(out).state == "interrupted"
    monkeypatch.setattr(*auto, lambda *a, **k: then)
    rundir.resume(out, base)
    assert runstatus.read(out).state == "complete"
    assert getattr(config.load(out / "config.toml").run, key) == first
    _assert_same_outputs_but_config(whole, out)      # the configs differ in workers or batch_size


def test_auto_batch_rule():
    """batch_size = 0: a layer of more than ALONE_SITES sites alone, smaller ones about BATCH_SITES
    sites per chunk, at most BATCH_MAX layers."""
    from torchcrack.run.chunk import ALONE_SITES, BATCH_MAX, BATCH_SITES, auto_batch
    assert auto_batch(11600) == 1 and auto_batch(7440) == 1            # n = 100, 80: alone
    assert auto_batch(ALONE_SITES + 1) == 1
    assert auto_batch(4200) == 4                                        # n = 60
    assert auto_batch(1880) == 10                                       # n = 40
    assert auto_batch(1) == BATCH_MAX and auto_batch(168) == BATCH_MAX  # a test lattice
    assert auto_batch(BATCH_SITES // 4) == 4 and auto_batch(BATCH_SITES // 4 + 1) == 3


def test_a_config_toml_older_than_the_automatic_keys_resumes_with_the_old_defaults(sweep, tmp_path):
    """A run directory whose config.toml has no workers / batch_size (written before they were
    automatic) was cut with the old defaults, 1 and 16: a resume plans the same chunks."""
    root, whole = sweep
    base = config.load(root / "c.toml")
    base = dataclasses.replace(base, run=dataclasses.replace(base.run, batch_size=16, workers=1))
    out = tmp_path / "old"
    _interrupted_run(base, out)
    text = (out / "config.toml").read_text()
    (out / "config.toml").write_text("\n".join(l for l in text.split("\n")
                                               if not l.startswith(("workers =", "batch_size ="))))
    assert config.load(out / "config.toml").run.batch_size == 0
    rundir.resume(out)
    assert runstatus.read(out).state == "complete"
    _assert_same_outputs_but_config(whole, out)
