"""Runs that cannot be corrupted (issue 23): one writer, checked checkpoints, no orphans,
fail fast on size, one line for bad input, idempotent resume, the smaller guarantees."""
from __future__ import annotations

import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from torchcrack.run import budget, checkpoint, config, executor, rundir, runfiles, runlock, runstatus
from torchcrack.base import paths
from torchcrack.cli import main

from resume_sweep import SWEEP, _files  # noqa: E402


def _env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("TORCHCRACK_")}
    env["TORCHCRACK_SEGMENT_PASSES"] = "40"          # kill and pause points mid-chunk on any machine
    env.update(extra)
    return env


def _cli(*args, **env):
    return subprocess.Popen([sys.executable, "-m", "torchcrack", *args, "--quiet"], env=_env(**env),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _same_as_whole(whole: Path, out: Path) -> None:
    a, b = _files(whole), _files(out)
    assert sorted(a) == sorted(b)
    assert [k for k in a if a[k] != b[k]] == []


def _interrupted(root: Path, out: Path, monkeypatch) -> None:
    """The sweep run into out in segments of 40 passes, stopped by a KeyboardInterrupt once chunk 0
    has a checkpoint and its previous one (its second segment is written, its last is not)."""
    monkeypatch.setenv("TORCHCRACK_SEGMENT_PASSES", "40")
    ck = paths.checkpoint(out, 0)

    def interrupt(p):
        if checkpoint.previous_of(ck).exists():
            raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        rundir.run(config.load(root / "c.toml"), out, progress=interrupt)
    monkeypatch.delenv("TORCHCRACK_SEGMENT_PASSES")
    assert not checkpoint.load(ck)["done"]


def _replace_with(path: Path, data: dict) -> None:
    """Write checkpoint ``data`` (a valid digest) at ``path`` without touching its .prev."""
    tmp = path.with_name("tmp.pt")
    data = {k: v for k, v in data.items() if k != "format"}
    checkpoint.save(tmp, data)
    os.replace(tmp, path)


# ---------------------------------------------------------------- 1. one writer, for real

def test_a_live_pid_on_this_host_is_never_stale_whatever_its_heartbeat(tmp_path):
    (tmp_path / "run.lock").write_text(json.dumps(dict(pid=os.getpid(), host=runlock.host(), started=0.0,
                                                       heartbeat=time.time() - 10 * runlock.STALE_AFTER)))
    with pytest.raises(runlock.LockedError, match="live writer"):
        runlock.acquire(tmp_path)
    # the same pid reused by another process (another start time) is gone
    info = json.loads((tmp_path / "run.lock").read_text())
    info["proc_start"] = (runlock.process_start(os.getpid()) or 0) + 1
    (tmp_path / "run.lock").write_text(json.dumps(info))
    if runlock.process_start(os.getpid()) is not None:
        lock = runlock.acquire(tmp_path)
        assert "another process" in lock.taken_over
        lock.release()


@pytest.mark.parametrize("content", [b"", b"[1, 2]", b"\xff\xfe", b'{"pid": "x", "host": 3}', b"{"])
def test_an_empty_or_unreadable_lock_is_stale_by_rule(tmp_path, content):
    (tmp_path / "run.lock").write_bytes(content)
    assert runlock.stale_reason(runlock.read(tmp_path)) is not None
    lock = runlock.acquire(tmp_path)
    assert "empty or unreadable" in lock.taken_over
    assert runlock.read(tmp_path)["pid"] == os.getpid()
    lock.release()
    assert not (tmp_path / "run.lock").exists()


def test_a_writer_that_lost_its_lock_writes_nothing(tmp_path):
    lock = runlock.acquire(tmp_path)
    lock.check()
    (tmp_path / "run.lock").write_text(json.dumps(dict(pid=1, host="elsewhere", started=1.0, heartbeat=time.time())))
    with pytest.raises(runlock.LostError, match="lost the lock"):
        lock.check()
    manifest = runfiles.Manifest(tmp_path, dict(status="running"), guard=lock.check)
    with pytest.raises(runlock.LostError):
        manifest.update(status="interrupted")
    assert not (tmp_path / "manifest.json").exists()
    with pytest.raises(runlock.LostError):
        lock.beat()
    lock.release()                       # not its lock: left to its owner
    assert runlock.read(tmp_path)["host"] == "elsewhere"


@pytest.mark.slow
def test_a_paused_writer_on_another_host_loses_the_lock_and_the_run_stays_whole(sweep, tmp_path):
    """The issue's sequence (kill -STOP, a resume past the stale limit, kill -CONT) with short
    limits: writer A plays a writer on another host (a shared filesystem, where only the heartbeat
    can tell); the resume takes over and completes; A, continued, exits 1 saying it lost the lock,
    and the run's files are the uninterrupted run's."""
    root, whole = sweep
    out = tmp_path / "z1"
    hooks = dict(TORCHCRACK_LOCK_STALE="1.5", TORCHCRACK_LOCK_BEAT="0.1")
    a = _cli("run", str(root / "c.toml"), "--out", str(out), TORCHCRACK_LOCK_HOST="other-host", **hooks)
    deadline = time.monotonic() + 120
    while not list((out / "checkpoints").glob("chunk*.pt")) and time.monotonic() < deadline:
        time.sleep(0.02)
    os.kill(a.pid, signal.SIGSTOP)
    try:
        assert runstatus.read(out).state == "running"
        time.sleep(2.0)                                   # past the stale limit
        b = _cli("run", "--resume", str(out), **hooks)
        _, err = b.communicate(timeout=300)
        assert b.returncode == 0, err
    finally:
        os.kill(a.pid, signal.SIGCONT)
    _, err = a.communicate(timeout=120)
    assert a.returncode == 1 and "lost the lock" in err and len(err.strip().splitlines()) == 1, err
    assert runstatus.read(out).state == "complete"
    _same_as_whole(whole, out)
    man = json.loads((out / "manifest.json").read_text())
    assert man["status"] == "complete" and "heartbeat" in man["resumes"][0]["stale_lock"]


# ---------------------------------------------------------------- 2. checked state

def _u_offset(path: Path) -> tuple[int, int]:
    """(byte offset in the file, index) of a nonzero double of state.u in checkpoint ``path``."""
    u = torch.load(path, weights_only=True)["state"]["u"].contiguous()
    raw, flat = path.read_bytes(), u.flatten()
    i = int(torch.nonzero(flat).flatten()[len(torch.nonzero(flat)) // 2])
    at = raw.find(u.numpy().tobytes())
    assert at >= 0, "the tensor is stored uncompressed"
    return at + 8 * i, i


def test_a_flipped_bit_in_a_checkpoint_is_rejected_and_the_previous_one_taken(sweep, tmp_path, monkeypatch):
    root, whole = sweep
    out = tmp_path / "flip"
    _interrupted(root, out, monkeypatch)
    ck = paths.checkpoint(out, 0)
    assert ck.exists() and checkpoint.previous_of(ck).exists()
    at, _ = _u_offset(ck)
    raw = bytearray(ck.read_bytes())
    raw[at + 7] ^= 0x40                                   # the exponent's top bit: 1e-2 -> 1e306
    ck.write_bytes(bytes(raw))
    assert main(["run", "--resume", str(out), "--quiet"]) == 0
    _same_as_whole(whole, out)
    man = json.loads((out / "manifest.json").read_text())
    (note,) = man["notes"]
    assert note["chunk"] == 0 and "digest" in note["reason"] and note["then"] == "took the previous checkpoint"
    assert note["rejected"] == "checkpoints/chunk000.pt.rejected"


def test_a_checkpoint_of_the_wrong_schema_is_rejected_and_both_bad_restart_the_chunk(sweep, tmp_path, monkeypatch):
    root, whole = sweep
    out = tmp_path / "schema"
    _interrupted(root, out, monkeypatch)
    ck = paths.checkpoint(out, 0)
    good = checkpoint.load(ck)
    _replace_with(ck, dict(good, state={k: v for k, v in good["state"].items() if k != "alive"}))
    _replace_with(checkpoint.previous_of(ck), dict(good, state=dict(good["state"], u=good["state"]["u"][:, :-1])))
    assert main(["run", "--resume", str(out), "--quiet"]) == 0
    _same_as_whole(whole, out)
    notes = json.loads((out / "manifest.json").read_text())["notes"]
    assert [n["chunk"] for n in notes] == [0, 0]
    assert "state.alive: missing" in notes[0]["reason"] and "state.u: shape" in notes[1]["reason"]
    assert notes[-1]["then"] == "started the chunk again from its beginning"


def test_a_non_finite_state_fails_its_layer_and_the_run_is_not_complete(sweep, tmp_path, capsys, monkeypatch):
    """A checkpoint whose digest is right but whose state holds a NaN (written so, not damaged
    after): the layer fails with the reason, its chunk mates finish, the run says failed."""
    root, whole = sweep
    out = tmp_path / "nan"
    _interrupted(root, out, monkeypatch)
    ck = paths.checkpoint(out, 0)
    data = checkpoint.load(ck)
    u = data["state"]["u"].clone()
    u[1, 3, 0] = float("nan")
    _replace_with(ck, dict(data, state=dict(data["state"], u=u)))
    assert main(["run", "--resume", str(out), "--quiet"]) == 1
    assert "not finite" in capsys.readouterr().err
    st = runstatus.read(out)
    assert st.state == "failed" and len(st.failed) == 1 and "not finite" in st.failed[0][1]
    energies = np.genfromtxt(out / "series.csv", delimiter=",", names=True)["energy"]
    assert np.isfinite(energies).all()


# ---------------------------------------------------------------- 3. no orphans

def _descendants(pid: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(d.name))
    out, todo = set(), [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.add(c)
            todo.append(c)
    return out


@pytest.mark.slow          # a pool of two spawned processes: about 8 s
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads the process tree from /proc")
def test_sigkill_of_a_pool_driver_leaves_no_process_behind(sweep, tmp_path):
    root, _ = sweep
    held = tmp_path / "held"
    held.mkdir()
    p = _cli("run", str(root / "c.toml"), "--out", str(tmp_path / "pool"), "--set", "run.workers=2",
             TORCHCRACK_HOLD=f"pass:3:{held}")
    deadline = time.monotonic() + 120
    while len(list(held.iterdir())) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert len(list(held.iterdir())) == 2, "both workers are in a segment"
    family = _descendants(p.pid)
    assert len(family) >= 3                          # two workers and the manager (and the resource tracker)
    p.kill()
    p.communicate(timeout=30)                        # their copies of stdout and stderr are closed too
    deadline = time.monotonic() + 10
    while [q for q in family if runlock.pid_alive(q)] and time.monotonic() < deadline:
        time.sleep(0.1)
    assert [q for q in family if runlock.pid_alive(q)] == []


# ---------------------------------------------------------------- 4. fail fast on size

def test_sizes_no_machine_holds_are_refused_by_the_rules(rejects):
    rejects("[lattice]\nn = 1000000\n", "[lattice] n must be an integer in [3, 10000]")
    rejects("[lattice]\nL = 1e300\n", "[lattice] L must be in [1e-06, 1e+06]")
    rejects("[sweep]\nsamples = 100000000\nCs = {min = 0.1, max = 1.0}\n", "[sweep] samples must be an integer")
    rejects("[run]\nthreads = 100000\n", "[run] threads must be an integer in [0, 1024]")
    rejects("[sweep]\nmu = [" + ", ".join(["1.0"] * 1000) + "]\nCs = [" + ", ".join(["0.5"] * 20000) + "]\n",
            "more than the 10,000,000 a run may have")


def test_a_run_that_cannot_fit_is_refused_before_anything_is_allocated(tmp_path, capsys, monkeypatch):
    cfg = config.load("configs/fig7.toml", ["lattice.n=3000"])
    est = budget.estimate(cfg)
    assert est.sites == budget.sites_of(3000) > 10_000_000 and est.bytes > 50e9
    with pytest.raises(budget.BudgetError, match="more than this machine's 24 GB"):
        budget.check(cfg, limit=24e9)
    monkeypatch.setattr(budget, "memory_limit", lambda: 24e9)
    monkeypatch.setattr(rundir, "resolved", lambda c: pytest.fail("resolved() builds the lattice"))
    out = tmp_path / "big"
    assert main(["run", "configs/fig7.toml", "--set", "lattice.n=3000", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "10,398,465 sites" in err and "GB peak memory" in err
    assert "more than this machine's 24 GB" in err and "lower [lattice] n" in err
    assert not out.exists()
    # the estimate follows the sites it predicts: n = 40's lattice has about the sites estimated
    from torchcrack.run import chunk
    assert abs(chunk.lattice_of(config.LatticeConfig(n=40), 0).n_sites / budget.sites_of(40) - 1) < 0.05


def test_a_large_run_states_its_estimate_before_it_starts(sweep, tmp_path, capsys, monkeypatch):
    root, _ = sweep
    monkeypatch.setattr(budget, "LARGE_WORK", 1)
    assert main(["run", str(root / "c.toml"), "--out", str(tmp_path / "r"), "--set", "run.C_end=0.2",
                 "--set", "run.snapshots=[]"]) == 0
    err = capsys.readouterr().err
    assert err.startswith("torchcrack: 8 layers of about ") and "peak memory" in err


# ---------------------------------------------------------------- 5. one line for every bad input

def _one_line(argv, code, text, capsys):
    assert main(argv) == code
    err = capsys.readouterr().err
    assert text in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err


def test_bad_paths_and_files_get_one_line(sweep, tmp_path, capsys):
    root, whole = sweep
    _one_line(["run", str(tmp_path), "--out", str(tmp_path / "o")], 2, "is a directory, not a TOML file", capsys)
    (tmp_path / "latin1.toml").write_bytes("[model]\nmu = 1.0 # \xe9t\xe9\n".encode("latin-1"))
    _one_line(["run", str(tmp_path / "latin1.toml"), "--out", str(tmp_path / "o")], 2, "is not UTF-8", capsys)
    _one_line(["run", "--resume", str(tmp_path / "nothing")], 2, "holds no run yet", capsys)
    _one_line(["run", "--resume"], 2, "needs --out", capsys)
    # a run directory whose manifest or members table is not a run's
    for name, content in (("manifest.json", "[1, 2]"), ("manifest.json", "{"), ("members.csv", "a,b\n1,2\n")):
        d = tmp_path / f"bad-{name}-{len(content)}"
        d.mkdir()
        (d / "config.toml").write_text((whole / "config.toml").read_text())
        (d / "manifest.json").write_text(content if name == "manifest.json" else
                                         (whole / "manifest.json").read_text())
        if name == "members.csv":
            (d / name).write_text(content)
        _one_line(["status", str(d)], 2, "is not a run directory", capsys)
        if name == "manifest.json":
            _one_line(["run", "--resume", str(d)], 2, "not a resumable run directory", capsys)
    # a run directory's config.toml that is not TOML, read by stats; an output folder under a file
    d = tmp_path / "garbled"
    d.mkdir()
    (d / "config.toml").write_text("[[[")
    (d / "manifest.json").write_text(json.dumps(dict(status="complete", layers=8)))
    _one_line(["stats", str(d)], 2, "is not valid TOML", capsys)
    (tmp_path / "afile").write_text("x")
    _one_line(["theory1d", "--quick", "--quiet", "--out", str(tmp_path / "afile" / "sub")], 1, "Not a directory",
              capsys)
    # a lock holding a list: stale by rule, read as such
    d = tmp_path / "list-lock"
    d.mkdir()
    (d / "manifest.json").write_text(json.dumps(dict(status="running", layers=8)))
    (d / "run.lock").write_text("[1, 2]")
    assert main(["status", str(d)]) == 0
    assert "empty or unreadable" in capsys.readouterr().out


def test_a_closed_stdout_ends_quietly(sweep):
    root, whole = sweep
    p = subprocess.Popen([sys.executable, "-m", "torchcrack", "status", str(whole)], env=_env(),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.close()                                   # `| head -0`: the reader is gone before the first line
    err = p.stderr.read().decode()
    p.wait(timeout=60)
    assert p.returncode == 128 + signal.SIGPIPE and "Traceback" not in err and "Exception" not in err, err


# ---------------------------------------------------------------- 6. idempotent resume

@pytest.mark.slow      # three runs of the sweep: about 13 s
def test_one_command_line_starts_continues_and_finishes(sweep, tmp_path, capsys):
    """`run CONFIG --out DIR --resume` on nothing starts the run; on a directory a kill left with
    only its lock, or before its manifest, starts it too; requeued after it finished, does nothing."""
    root, whole = sweep
    cfg = str(root / "c.toml")
    out = tmp_path / "requeued"
    assert main(["run", cfg, "--out", str(out), "--resume", "--quiet"]) == 0
    _same_as_whole(whole, out)
    # only a lock (SIGKILL right after it was made): a dead pid of this host
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    lock_only = tmp_path / "lock-only"
    lock_only.mkdir()
    (lock_only / "run.lock").write_text(json.dumps(dict(pid=dead.pid, host=runlock.host(), started=0.0,
                                                        heartbeat=time.time())))
    assert rundir.vacant(lock_only)
    assert main(["run", cfg, "--out", str(lock_only), "--quiet"]) == 0        # run --out starts it too
    _same_as_whole(whole, lock_only)
    assert "gone" in json.loads((lock_only / "manifest.json").read_text())["stale_lock"]
    # killed before its manifest: lock, config.toml, empty folders; --resume alone starts it from its config
    early = tmp_path / "early"
    for d in ("snapshots", "removals", "checkpoints", "images"):
        (early / d).mkdir(parents=True)
    (early / "config.toml").write_text((whole / "config.toml").read_text())
    (early / "run.lock").write_bytes(b"")               # a full disk's empty lock
    (early / ".config.toml.abc.tmp").write_text("x")
    assert main(["run", "--resume", str(early), "--quiet"]) == 0
    _same_as_whole(whole, early)
    capsys.readouterr()
    assert main(["run", cfg, "--out", str(early), "--resume", "--quiet"]) == 0
    assert "nothing to do" in capsys.readouterr().out


def test_run_out_on_an_unfinished_run_says_to_resume_it(sweep, tmp_path, capsys, monkeypatch):
    root, whole = sweep
    out = tmp_path / "half"
    _interrupted(root, out, monkeypatch)
    _one_line(["run", str(root / "c.toml"), "--out", str(out), "--quiet"], 2,
              f"holds an unfinished run (interrupted); continue it with `torchcrack run --resume {out}`", capsys)
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    _one_line(["run", str(root / "c.toml"), "--out", str(tmp_path / "other"), "--quiet"], 2,
              "holds files that are not a run's", capsys)
    _one_line(["run", str(root / "c.toml"), "--out", str(tmp_path / "other"), "--resume", "--quiet"], 2,
              "is not a run directory", capsys)


# ---------------------------------------------------------------- 7. the smaller ones

def test_outputs_are_readable_as_the_umask_allows(sweep):
    root, whole = sweep
    mask = os.umask(0o022)
    os.umask(mask)
    modes = {str(p.relative_to(whole)): stat.S_IMODE(p.stat().st_mode) for p in whole.rglob("*") if p.is_file()}
    assert modes and all(m == 0o666 & ~mask for m in modes.values()), modes


@pytest.mark.slow
def test_wall_seconds_counts_the_killed_writers_time(sweep, tmp_path):
    root, whole = sweep
    out = tmp_path / "killed"
    p = _cli("run", str(root / "c.toml"), "--out", str(out), TORCHCRACK_FAULT="chunk-done:1",
             TORCHCRACK_LOCK_BEAT="0.1")
    p.communicate(timeout=300)
    assert p.returncode == -signal.SIGKILL
    killed = json.loads((out / "manifest.json").read_text())["wall_seconds"]
    assert killed > 0.5                          # a chunk's worth of segments, counted by the heartbeat
    p = _cli("run", "--resume", str(out))
    _, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    man = json.loads((out / "manifest.json").read_text())
    assert man["resumes"][-1]["previous_wall_seconds"] == killed and man["wall_seconds"] > killed


@pytest.mark.slow
@pytest.mark.skipif(not executor.have_distributed(), reason="dask.distributed not installed")
def test_a_local_cluster_opens_no_dashboard_and_no_port_beyond_loopback():
    import psutil
    cluster = executor.local_cluster(1)
    try:
        pids = [os.getpid(), *(p.pid for p in psutil.Process().children(recursive=True))]
        ports = [c.laddr for pid in pids for c in psutil.Process(pid).net_connections("tcp")
                 if c.status == psutil.CONN_LISTEN]
        assert ports and all(a.ip == "127.0.0.1" for a in ports) and 8787 not in [a.port for a in ports]
        try:
            import cryptography  # noqa: F401
            assert cluster.scheduler_address.startswith("tls://")
        except ImportError:
            pass
    finally:
        cluster.close()
