"""The Dask executor (issue 9): a cluster started by the test, outputs equal to the in-process run's."""
from __future__ import annotations

import dataclasses
import os
import signal
import threading
import time

import pytest

distributed = pytest.importorskip("distributed")

from torchcrack.run import config, rundir  # noqa: E402
from test_resume import SWEEP, _files  # noqa: E402


def _without_how(files: dict) -> dict:
    """The config copies less the keys that say how the run executes."""
    files = dict(files)
    for name in ("config.toml", "dataset/config.toml"):
        if name in files:
            files[name] = b"\n".join(l for l in files[name].split(b"\n") if not l.startswith((b"executor", b"scheduler")))
    return files


@pytest.fixture(scope="module")
def baseline(tmp_path_factory):
    root = tmp_path_factory.mktemp("dask")
    (root / "c.toml").write_text(SWEEP)
    cfg = config.load(root / "c.toml")
    return cfg, _without_how(_files(rundir.run(cfg, root / "local")))


def _on(cfg, address):
    return dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, executor="dask", scheduler=address))


def test_dask_cluster_gives_the_in_process_outputs(baseline, tmp_path):
    cfg, want = baseline
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        out = rundir.run(_on(cfg, cluster.scheduler_address), tmp_path / "dask")
    assert _without_how(_files(out)) == want


@pytest.mark.slow
def test_a_killed_worker_leaves_no_gap(baseline, tmp_path):
    """SIGKILL one of two worker processes while segments run: its segment is run again from
    the chunk's last checkpoint and every output is the same as without the kill."""
    cfg, want = baseline
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        killed = []

        def kill_one():
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline:
                busy = [w for w, tasks in client.processing().items() if tasks]
                if busy:
                    time.sleep(0.3)                  # inside the segment
                    pid = client.run(os.getpid, workers=busy[:1])[busy[0]]
                    os.kill(pid, signal.SIGKILL)
                    killed.append(pid)
                    return
                time.sleep(0.05)

        t = threading.Thread(target=kill_one)
        t.start()
        out = rundir.run(_on(cfg, cluster.scheduler_address), tmp_path / "killed")
        t.join()
    assert killed
    assert _without_how(_files(out)) == want


def test_dask_tasks_run_with_the_configured_torch_threads(baseline):
    """``[run] threads`` reaches a Dask worker: each task (chunk.advance) sets it in the thread that
    runs the worker's tasks (OpenMP's thread count is per thread: the worker's event loop keeps 1)."""
    import torch
    from torchcrack.run import chunk, executor
    cfg, _ = baseline
    cfg = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, threads=2))
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        threads = lambda: client.submit(torch.get_num_threads, pure=False).result()   # noqa: E731
        assert threads() != 2                   # a worker of one thread: 1 unless a task sets it
        with executor.make("dask", 1, cluster.scheduler_address) as ex:
            ex.submit(0, chunk.advance, cfg, chunk.plan(cfg.members(), 3)[0], None, 0.0)
            (key, res), = list(ex.completed())
        assert key == 0 and res["segment"] == 1 and not res["done"]
        assert threads() == 2


def test_missing_dask_is_a_clear_error(monkeypatch):
    import builtins
    from torchcrack.run import executor
    real = builtins.__import__

    def no_dask(name, *a, **kw):
        if name.startswith("distributed"):
            raise ImportError(name)
        return real(name, *a, **kw)

    monkeypatch.setattr(builtins, "__import__", no_dask)
    with pytest.raises(ImportError, match=r"torchcrack\[dask\]"):
        executor.make("dask")


def test_auto_workers_on_a_scheduler_count_its_workers(baseline, monkeypatch):
    """workers = 0 with a scheduler's address: one chunk per thread of that cluster's workers
    (not this machine's cores), at most one per layer."""
    from torchcrack.run import executor
    cfg, _ = baseline
    monkeypatch.setattr(executor, "AUTO_MIN_WORK", 0)
    monkeypatch.setattr(executor, "usable_cores", lambda: 1)
    assert cfg.run.workers == 0 and rundir.resolved(cfg).run.workers == 1
    with distributed.LocalCluster(n_workers=3, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        assert rundir.resolved(_on(cfg, cluster.scheduler_address)).run.workers == 3
