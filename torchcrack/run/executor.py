"""Where a sweep's segments run: this process, a process pool, or a Dask cluster.

One small interface (:class:`Executor`): ``submit(key, fn, *args)`` queues a task,
``completed()`` yields ``(key, result)`` as tasks finish (a task that raised yields its
exception as the result), ``stop`` is a token a task polls to end early (``set()`` by the
driver on SIGINT/SIGTERM), ``report(key)`` a progress callable for the task or None.
Tasks are :func:`torchcrack.run.chunk.advance` segments: they take a checkpoint and return
the next one with their rows and snapshots, so the driver alone writes the run directory
(no shared filesystem), and a task lost with its worker is simply run again from the
same checkpoint.

- ``"local"``: in this process, one task at a time (``workers = 1``), or a pool of
  ``workers`` processes forked by a fork server that has imported torch (:func:`context`;
  ``workers = 0``, the default, is resolved by the run directory with :func:`auto_workers`);
  a pool broken by a killed process is rebuilt and its unfinished tasks submitted again.
- ``"dask"``: ``dask.distributed`` (``pip install "torchcrack[dask]"``) on the scheduler at
  ``[run] scheduler`` (``tcp://host:8786``), or on a ``LocalCluster`` of ``workers``
  processes with one thread each when no address is given (:func:`local_cluster`: loopback
  only, TLS, no dashboard). Dask reruns a task whose
  worker died; a task that still fails (``KilledWorker``) is resubmitted by the driver.

Pool and LocalCluster processes ignore SIGINT: a Ctrl-C, sent to the whole process group,
reaches the driver alone, which sets ``stop``; each running segment then ends at its next
pass and comes back to be checkpointed. A pool's processes (its workers and its manager)
end within a second of the driver's death by any signal (:func:`watch_parent`); Dask's
LocalCluster workers end with their nanny's lost connection.
"""
from __future__ import annotations

import itertools
import os
import threading
import time
from typing import Any, Callable, Iterator

EXECUTORS = ("local", "dask")
RESUBMITS = 3          # a task lost this many more times fails the run


class Executor:
    """Interface; see the module docstring. ``capacity``: tasks it runs at once."""

    stop: Any
    capacity: int = 1
    # set by the driver's signal handler: a task whose process is lost from then on comes back
    # as an error (its last checkpoint stands) instead of being run again on a new process
    stopping: bool = False

    def submit(self, key, fn: Callable, *args) -> None:
        raise NotImplementedError

    def completed(self) -> Iterator[tuple[Any, Any]]:
        raise NotImplementedError

    def report(self, key) -> Callable | None:
        return None

    def progress(self) -> dict:
        """Latest progress reported per key (what ``report(key)`` was called with)."""
        return {}

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class InProcess(Executor):
    """Runs each task when its result is asked for, in this process."""

    def __init__(self):
        self.stop = threading.Event()
        self.queue: list = []
        self._progress: dict = {}
        self.listener: Callable | None = None

    def submit(self, key, fn, *args):
        self.queue.append((key, fn, args))

    def report(self, key):
        def tell(value):
            self._progress[key] = value
            if self.listener is not None:
                self.listener()
        return tell

    def progress(self):
        return self._progress

    def completed(self):
        while self.queue:
            key, fn, args = self.queue.pop(0)
            try:
                result = fn(*args)
            except Exception as e:            # a KeyboardInterrupt goes through
                result = e
            yield key, result


class _Reporter:
    """Picklable progress callable of a pool task: posts (key, value) to a manager queue."""

    def __init__(self, queue, key, every: float = 0.5):
        self.queue, self.key, self.every, self.last = queue, key, every, 0.0

    def __call__(self, value):
        if time.monotonic() - self.last >= self.every:      # one IPC round trip per half second
            self.last = time.monotonic()
            self.queue.put((self.key, value))


def _ignore_sigint():
    """Pool processes leave Ctrl-C (sent to the whole process group) to the driver, which
    sets the stop token: the segment then ends at its next pass and is checkpointed."""
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)


ORPHAN_POLL = 0.5       # s between a pool process's looks at its parent


def watch_parent(parent: int, every: float = ORPHAN_POLL) -> None:
    """End this process (exit 1) within ``every`` seconds of the driver ``parent``'s death.

    A driver killed by SIGKILL cannot shut its pool down, and nothing else would end the pool's
    processes: a worker waits on a queue whose pipe it holds both ends of, the manager serves
    forever, and both keep the driver's stdout and stderr open. This daemon thread ends the
    process when its own parent changes (a spawned process's parent is the driver; a process
    forked by the fork server has the server: on that death it is given to init or a subreaper,
    which getppid shows) or the driver is gone or a zombie. The fork server does not end before
    its children: each holds the pipe whose end it waits for, so these watch the driver itself."""
    from .runlock import pid_alive           # a zombie counts as gone (Linux's /proc)
    start = os.getppid()

    def loop():
        while os.getppid() == start and pid_alive(parent):
            time.sleep(every)
        os._exit(1)
    threading.Thread(target=loop, name="torchcrack-orphan-watch", daemon=True).start()


def _pool_process(parent: int, environ: dict | None = None) -> None:
    """Initializer of a pool's worker processes (and of its manager). ``environ``: the driver's
    environment when it made the pool, which a process forked by the fork server (started with
    the environment of its own day) takes over, as a spawned one would have it."""
    _ignore_sigint()
    if environ is not None and environ != dict(os.environ):
        os.environ.clear()
        os.environ.update(environ)
    watch_parent(parent)


def dask_setup(worker) -> None:
    """Dask preload of the LocalCluster's worker processes (``preload=[this module]``): they
    too leave Ctrl-C to the driver. Left to Python's default handler, SIGINT ends a worker's
    event loop with KeyboardInterrupt: the worker dies with its segment, its tasks wait for a
    worker that never comes, and the driver with them. Runs in the worker's main thread."""
    _ignore_sigint()


# what a fork server imports once, so that each pool process it forks starts with torch and the
# simulator loaded instead of importing them itself (about 4 s of CPU a process here)
PRELOAD = ["torchcrack.run.chunk", "torchcrack.run.executor"]


def context():
    """The multiprocessing context of a pool: on Linux a fork server that has imported
    :data:`PRELOAD`, elsewhere spawn (:func:`watch_parent` tells a killed driver from a live one
    by /proc there). Never a plain fork of the driver: forking after torch's OpenMP threads have
    started is unsafe, and the fork server forks from a process that imported torch but ran nothing."""
    import multiprocessing as mp
    import sys
    if sys.platform != "linux" or "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(PRELOAD)
    return ctx


class Pool(Executor):
    """``workers`` processes forked by a fork server (:func:`context`), one slot each.

    A key keeps its slot (its process) from one task to the next, so a chunk's next segment
    finds the relaxation its last one left there (stepping._continued) instead of replaying
    the removal history; the driver keeps at most ``capacity`` chunks in flight. A slot
    whose process died is rebuilt and its task submitted again."""

    def __init__(self, workers: int):
        self.ctx = context()
        self.capacity = workers
        from multiprocessing.managers import SyncManager
        self.manager = SyncManager(ctx=self.ctx)
        self.manager.start(_pool_process, (os.getpid(), dict(os.environ)))
        self.stop = self.manager.Event()
        self.queue = self.manager.Queue()
        self._progress: dict = {}
        self.tasks: dict = {}                 # key -> (fn, args), until finished
        self.futures: dict = {}               # future -> (key, slot, its pool)
        self.slot_of: dict = {}               # key -> slot
        self.lost: dict = {}
        self.pools = [self._new_pool() for _ in range(workers)]

    def _new_pool(self):
        from concurrent.futures import ProcessPoolExecutor
        return ProcessPoolExecutor(1, mp_context=self.ctx, initializer=_pool_process,
                                   initargs=(os.getpid(), dict(os.environ)))

    def _slot(self, key) -> int:
        if key not in self.slot_of:
            busy = [0] * len(self.pools)
            for k, s in self.slot_of.items():
                busy[s] += k in self.tasks
            self.slot_of[key] = busy.index(min(busy))
        return self.slot_of[key]

    def submit(self, key, fn, *args):
        from concurrent.futures.process import BrokenProcessPool
        self.tasks[key] = (fn, args)
        s = self._slot(key)
        try:
            fut = self.pools[s].submit(fn, *args)
        except BrokenProcessPool:              # its process died since the last submit
            self._rebuild(s)
            fut = self.pools[s].submit(fn, *args)
        self.futures[fut] = (key, s, self.pools[s])

    def _rebuild(self, s: int):
        self.pools[s].shutdown(wait=False, cancel_futures=True)
        self.pools[s] = self._new_pool()

    def report(self, key):
        return _Reporter(self.queue, key)

    def progress(self):
        while not self.queue.empty():
            k, v = self.queue.get()
            self._progress[k] = v
        return self._progress

    def completed(self):
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures.process import BrokenProcessPool
        while self.futures:
            done, _ = wait(list(self.futures), timeout=0.5, return_when=FIRST_COMPLETED)
            for fut in done:
                key, s, pool = self.futures.pop(fut)
                try:
                    result = fut.result()
                except BrokenProcessPool:          # its process died: rebuild the slot, rerun the task
                    self.lost[key] = self.lost.get(key, 0) + 1
                    if self.stopping:
                        self.tasks.pop(key, None)
                        yield key, RuntimeError(f"task {key} lost its process while stopping")
                        continue
                    if self.lost[key] > RESUBMITS:
                        self.tasks.pop(key, None)
                        yield key, RuntimeError(f"task {key} lost its process {self.lost[key]} times")
                        continue
                    if pool is self.pools[s]:
                        self._rebuild(s)
                    fn, args = self.tasks[key]
                    self.submit(key, fn, *args)
                    continue
                except Exception as e:
                    result = e
                self.tasks.pop(key, None)
                yield key, result

    def close(self):
        for p in self.pools:
            p.shutdown(wait=True, cancel_futures=True)
        self.manager.shutdown()


class _DaskStop:
    """Picklable stop token: a ``distributed.Event``, polled at most once a second."""

    def __init__(self, name: str):
        self.name, self._last, self._set = name, 0.0, False

    def _event(self):
        from distributed import Event
        return Event(self.name)

    def set(self):
        self._event().set()

    def is_set(self) -> bool:
        if not self._set and time.monotonic() - self._last > 1.0:
            self._last = time.monotonic()
            try:
                self._set = self._event().is_set()
            except Exception:
                return False
        return self._set

    def __getstate__(self):
        return dict(name=self.name, _last=0.0, _set=False)


def have_distributed() -> bool:
    """Whether ``dask.distributed`` is installed (``[run] executor = "dask"`` needs it)."""
    import importlib.util
    return importlib.util.find_spec("distributed") is not None


def _distributed():
    """``dask.distributed``, or an ImportError that says how to install it."""
    try:
        import distributed
    except ImportError:
        raise ImportError('[run] executor = "dask" needs dask.distributed: pip install "torchcrack[dask]"') from None
    return distributed


def local_cluster(workers: int):
    """A ``LocalCluster`` of ``workers`` one-thread processes that opens nothing nobody asked for.

    Its scheduler and workers listen on 127.0.0.1 only, on ports the system picks; with
    ``cryptography`` installed (the ``dask`` extra) every connection is TLS with credentials
    made for this cluster alone (``Security.temporary``: no other process can connect). The
    scheduler's HTTP server, which distributed always starts (on 8787 unless told otherwise),
    gets a system-picked loopback port and no routes: no dashboard, no metrics."""
    import dask
    from distributed import LocalCluster
    from distributed.security import Security
    try:
        security = Security.temporary()
    except ImportError:               # no cryptography: loopback ports without TLS
        security = None
    quiet = {"distributed.scheduler.http.routes": [], "distributed.worker.http.routes": []}
    with dask.config.set(quiet):
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                            dashboard_address="127.0.0.1:0", worker_dashboard_address=None,
                            scheduler_kwargs=dict(dashboard=False), security=security, preload=[__name__])


class Dask(Executor):
    """Tasks on a ``dask.distributed`` cluster; see the module docstring."""

    _ids = itertools.count()

    def __init__(self, scheduler: str = "", workers: int = 1):
        Client = _distributed().Client
        self.cluster = None
        if scheduler:
            self.client = Client(scheduler)
        else:
            # worker processes in this process group: Ctrl-C reaches them too (see dask_setup)
            self.cluster = local_cluster(workers)
            self.client = Client(self.cluster)
        self.stop = _DaskStop(f"torchcrack-stop-{time.time_ns()}-{next(self._ids)}")
        self.capacity = max(1, sum(self.client.nthreads().values()))
        self.where: dict = {}                 # key -> the worker that ran its last task
        self.tasks: dict = {}
        self.futures: dict = {}
        self.lost: dict = {}
        from distributed import as_completed
        self.pending = as_completed()

    def submit(self, key, fn, *args):
        self.tasks[key] = (fn, args)
        # preferably where the key's last task ran: the relaxation it left is reused there
        near = dict(workers=[self.where[key]], allow_other_workers=True) if key in self.where else {}
        fut = self.client.submit(fn, *args, pure=False, retries=1, **near)
        self.futures[fut.key] = key
        self.pending.add(fut)

    def completed(self):
        from distributed.client import FutureCancelledError
        for fut in self.pending:
            key = self.futures.pop(fut.key)
            try:
                result = fut.result()
                ran = self.client.who_has(fut).get(fut.key)
                if ran:
                    self.where[key] = ran[0]
            except (KeyboardInterrupt, FutureCancelledError):
                raise
            except Exception as e:              # KilledWorker and friends: run it again
                self.lost[key] = self.lost.get(key, 0) + 1
                if (not self.stopping and self.lost[key] <= RESUBMITS
                        and type(e).__name__ in ("KilledWorker", "CommClosedError")):
                    fn, args = self.tasks[key]
                    self.submit(key, fn, *args)
                    continue
                result = e
            self.tasks.pop(key, None)
            yield key, result

    def close(self):
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()


# below this much work (layers x sites x C_end) a run stays in one process: starting a pool
# costs about 3 s here (its fork server imports torch, each process builds its lattice), and on
# 2 cores a second process gave 0.74-0.90x the wall time of one at 90,240 (16 layers
# of n = 40 to C = 3: docs/performance.md, "Workers and threads"), about 40 s in one process
AUTO_MIN_WORK = 50_000


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity where the platform tells it)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:             # macOS, Windows
        return max(1, os.cpu_count() or 1)


def cpu_model() -> str:
    """This machine's CPU model (Linux's /proc/cpuinfo, else what platform knows), for reports and cards."""
    import platform
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def cluster_cores(scheduler: str) -> int:
    """The threads of the workers on the Dask scheduler at ``scheduler`` (a short-lived client)."""
    with _distributed().Client(scheduler) as client:
        return max(1, sum(client.nthreads().values()))


def auto_workers(layers: int, sites: int, C_end: float, cores: int | None = None) -> int:
    """``[run] workers = 0``: processes for a run of ``layers`` layers of ``sites`` sites to ``C_end``.

    One per usable core (at most one per layer) when layers x sites x C_end reaches
    :data:`AUTO_MIN_WORK`, else 1 (this process: a small run would wait on the start-up)."""
    cores = usable_cores() if cores is None else cores
    if layers * sites * C_end < AUTO_MIN_WORK:
        return 1
    return max(1, min(cores, layers))


def make(kind: str, workers: int = 1, scheduler: str = "") -> Executor:
    """The executor ``[run] executor`` names. (``[run] threads`` is set by each task,
    :func:`torchcrack.run.chunk.advance`, in whatever process it runs.)"""
    if kind not in _MAKE:
        raise ValueError(f"run.executor must be one of {EXECUTORS}, got {kind!r}")
    return _MAKE[kind](workers, scheduler)


# [run] executor -> its executor, from (workers, scheduler); and whether it runs on a cluster of its own
_MAKE = {"local": lambda workers, scheduler: InProcess() if workers <= 1 else Pool(workers),
         "dask": lambda workers, scheduler: Dask(scheduler, workers)}
CLUSTERED = {"local": False, "dask": True}
