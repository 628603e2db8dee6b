"""Where parallel work runs: in this process (the default, as before), on a local Dask cluster of N worker
processes, or on a running Dask scheduler whose workers may sit on other machines.

    with planner.parallel.where(workers=2):               # or scheduler="tcp://HOST:8786", client=, cluster=
        data = generate(robot, settings)                  # every parallel loop inside goes to the cluster

    with planner.parallel.where(workers=2) as run:
        results = run.map(task, [(a, b), (c, d)], desc="label")   # task(a, b), task(c, d), in task order

The parallel loops of the library (SDF data generation and its exact labelling, self-collision labelling,
``planner plan`` over a problem file, the ``planner bench`` runs) ask ``current()`` for the runner of the
innermost ``where`` block. Tasks are top-level functions with picklable arguments; what a task loads
(robots, models) goes through the per-process caches (``planner.cache``), so each worker loads it once.
Every task's result depends on its arguments only (chunks are seeded by their index), so a run writes
the same arrays and rows on 1, 2 or 8 workers as in-process. A worker that dies mid-run loses nothing:
the scheduler runs its tasks again elsewhere (and a task that raises is retried ``retries`` times).

A cluster by hand: ``dask scheduler`` on one machine (it listens on tcp://HOST:8786), then
``dask worker tcp://HOST:8786 --nworkers 2 --nthreads 1`` on each machine that has this package installed
(the same version); then ``planner ... --scheduler tcp://HOST:8786``.
"""

from __future__ import annotations

import contextlib
import contextvars
import logging
import uuid
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any

from .errors import InputError, PlannerError

CONNECT_TIMEOUT_S = 5  # a scheduler that does not answer within this is reported, not waited for
WORKER_WAIT_S = 60  # a scheduler with no workers yet: how long to wait for the first one
RETRIES = 2  # a task that raises is run again this many times before its error is raised here

_CURRENT: contextvars.ContextVar[Runner | None] = contextvars.ContextVar("planner_runner", default=None)


def _call(index: int, fn: Callable, args: tuple) -> tuple[int, Any]:
    return index, fn(*args)


class Runner:
    """Runs ``fn(*args)`` for each task: in this process (``n_jobs`` > 1: on local cores with joblib), or on the
    Dask cluster behind ``client``. ``map`` returns results in task order, ``imap`` yields ``(index, result)``
    as tasks finish; both show one progress bar over the tasks wherever they run."""

    def __init__(self, client=None, n_jobs: int = 1, backend: str = "loky", description: str | None = None):
        if n_jobs < 1:
            raise InputError(f"n_jobs must be >= 1; got {n_jobs}")
        self.client, self.n_jobs, self.backend = client, n_jobs, backend
        self.description = description or (
            "in-process" if client is None else f"Dask scheduler {client.scheduler.address}"
        )

    @property
    def distributed(self) -> bool:
        """True when tasks go to Dask workers (not this process)."""
        return self.client is not None

    @property
    def workers(self) -> int:
        """Worker processes tasks run on now (in-process: ``n_jobs``)."""
        if self.client is None:
            return self.n_jobs
        return len(self.client.scheduler_info(n_workers=-1)["workers"])

    def __repr__(self) -> str:
        return f"Runner({self.description}, {self.workers} worker(s))"

    def map(
        self, fn: Callable, tasks: Iterable[tuple], desc: str = "tasks", progress: bool = True, retries: int = RETRIES
    ) -> list:
        """``[fn(*args) for args in tasks]``, run where this runner runs."""
        tasks = list(tasks)
        out: list = [None] * len(tasks)
        for i, result in self.imap(fn, tasks, desc, progress, retries):
            out[i] = result
        return out

    def imap(
        self, fn: Callable, tasks: Iterable[tuple], desc: str = "tasks", progress: bool = True, retries: int = RETRIES
    ) -> Iterator[tuple[int, Any]]:
        """``(index, fn(*tasks[index]))`` in the order the tasks finish; an error raised by a task (after its
        retries) is raised here and cancels the tasks not yet done."""
        tasks = [tuple(args) for args in tasks]
        with _progress_bar(len(tasks), desc, progress and bool(tasks)) as bar:
            if self.client is not None:
                results = self._dask(fn, tasks, desc, retries)
            elif self.n_jobs == 1 or len(tasks) <= 1:
                results = (_call(i, fn, args) for i, args in enumerate(tasks))
            else:
                import joblib

                calls = (joblib.delayed(_call)(i, fn, args) for i, args in enumerate(tasks))
                with joblib.parallel_backend(self.backend, n_jobs=self.n_jobs):
                    results = joblib.Parallel(return_as="generator_unordered")(calls)
            for item in results:
                bar.update()
                yield item

    def _dask(self, fn: Callable, tasks: list[tuple], desc: str, retries: int) -> Iterator[tuple[int, Any]]:
        from distributed import as_completed
        from distributed.scheduler import KilledWorker

        token = uuid.uuid4().hex[:8]
        name = "".join(c if c.isalnum() else "-" for c in desc) or getattr(fn, "__name__", "task")
        futures = {
            self.client.submit(fn, *args, key=f"{name}-{token}-{i}", retries=retries, pure=False): i
            for i, args in enumerate(tasks)
        }
        pending = set(futures)
        try:
            for future in as_completed(list(futures), loop=self.client.loop):
                try:
                    result = future.result()
                except KilledWorker as exc:
                    raise PlannerError(
                        f"task {futures[future]} of '{desc}' was running on every worker that died for it "
                        f"(distributed.scheduler.allowed-failures); it may be what kills them: {exc}"
                    ) from exc
                pending.discard(future)
                yield futures[future], result
                future.release()
        finally:
            if pending:
                self.client.cancel(list(pending))


def current() -> Runner:
    """The runner of the innermost ``where`` block in this context; in-process (serial) outside any."""
    return _CURRENT.get() or Runner()


@contextlib.contextmanager
def use(runner: Runner) -> Iterator[Runner]:
    """Make ``runner`` the one ``current()`` returns inside the block."""
    token = _CURRENT.set(runner)
    try:
        yield runner
    finally:
        _CURRENT.reset(token)


def _connect(address: str):
    from distributed import Client

    try:
        return Client(address, timeout=f"{CONNECT_TIMEOUT_S}s", set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise InputError(
            f"no Dask scheduler answers at {address} within {CONNECT_TIMEOUT_S} s ({exc}); start one with "
            f"`dask scheduler` and workers with `dask worker {address}`, or use --workers N for a local cluster"
        ) from exc
    except ValueError as exc:  # an address distributed cannot parse
        raise InputError(f"--scheduler '{address}' is not a Dask scheduler address (tcp://HOST:PORT): {exc}") from exc


@contextlib.contextmanager
def _quiet(name: str, level: int = logging.ERROR) -> Iterator[None]:
    logger = logging.getLogger(name)
    before = logger.level
    logger.setLevel(level)
    try:
        yield
    finally:
        logger.setLevel(before)


@contextlib.contextmanager
def where(scheduler: str | None = None, workers: int | None = None, *, client=None, cluster=None) -> Iterator[Runner]:
    """The block's parallel loops run on: the scheduler at ``scheduler`` (``tcp://HOST:8786``), a local cluster of
    ``workers`` processes (one thread each; closed at the end of the block), an existing ``distributed.Client``
    or cluster object, or in this process when none is given. Yields the ``Runner`` (``current()`` inside)."""
    given = [name for name, v in (("scheduler", scheduler), ("workers", workers), ("client", client),
                                  ("cluster", cluster)) if v is not None]  # fmt: skip
    if len(given) > 1:
        raise InputError(f"give one of scheduler, workers, client, cluster; got {', '.join(given)}")
    with contextlib.ExitStack() as stack:
        if scheduler is not None:
            client = stack.enter_context(_connect(str(scheduler)))
            description = f"Dask scheduler {client.scheduler.address}"
            if not client.scheduler_info(n_workers=-1)["workers"]:
                logging.getLogger(__name__).warning("no worker at %s yet; waiting %d s", scheduler, WORKER_WAIT_S)
                try:
                    client.wait_for_workers(1, timeout=WORKER_WAIT_S)
                except TimeoutError as exc:
                    raise PlannerError(
                        f"the Dask scheduler at {scheduler} has no workers after {WORKER_WAIT_S} s; start them "
                        f"with `dask worker {scheduler}` on each machine"
                    ) from exc
        elif workers is not None:
            if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
                raise InputError(f"workers must be an integer >= 1; got {workers!r}")
            from distributed import Client, LocalCluster

            stack.enter_context(_quiet("distributed"))  # the cluster's start and close notes are INFO lines
            local = stack.enter_context(
                LocalCluster(
                    n_workers=workers,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=":0",  # a free port: never a clash with another cluster's 8787
                    silence_logs=logging.ERROR,
                )
            )
            client = stack.enter_context(Client(local, set_as_default=False))
            description = f"local Dask cluster, {workers} worker process(es) at {local.scheduler_address}"
        elif cluster is not None:
            from distributed import Client

            client = stack.enter_context(Client(cluster, set_as_default=False))
            description = f"Dask cluster {cluster.scheduler_address}"
        elif client is not None:
            description = f"Dask scheduler {client.scheduler.address}"
        else:
            description = "in-process"
        runner = Runner(client, description=description)
        yield stack.enter_context(use(runner))


def chunks(count: int, size: int) -> Sequence[slice]:
    """Slices ``[0, size), [size, 2 size), ...`` covering ``range(count)``: fixed by ``count`` and ``size`` alone,
    never by the number of workers (so chunk-seeded results are the same wherever they run)."""
    if size < 1:
        raise InputError(f"chunk size must be >= 1; got {size}")
    return [slice(s, min(s + size, count)) for s in range(0, count, size)]


class _NoBar:
    """What ``imap`` updates when no progress is shown: tqdm is not imported for one problem (20 ms of a cold start)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        return None

    def update(self, n: int = 1) -> None:
        return None


def _progress_bar(total: int, desc: str, show: bool):
    """A tqdm bar over ``total`` tasks, or a stand-in that shows nothing."""
    if not show:
        return _NoBar()
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit="task")
