"""Where independent jobs run: this process, a local process pool, or a Ray cluster.

One small interface for ``tenseg bench`` and the agents' sweeps::

    with open_backend("local", jobs=2) as backend:  # or open_backend("ray", address="auto")
        for index, result in backend.imap_unordered(function, items):
            ...  # results arrive as they finish; index is the item's position in items

``function`` must be a module-level function (it is pickled by reference) and every
item and result picklable. The results do not depend on the backend: each job is
computed from its item alone (seeds travel in the items), and with one BLAS thread
(:func:`run_job`, threadpoolctl): OpenBLAS's threaded kernels round differently from its
serial ones, and a Ray worker gets one thread where this process would take every core,
so without the limit the same job gave other last digits under Ray (seen on a 2-core
AMD EPYC).

* ``"local"``: ``jobs == 1`` runs in this process, in order; ``jobs > 1`` a
  ``multiprocessing.Pool`` whose workers ignore SIGINT (Ctrl-C is the caller's).
* ``"ray"``: each item is one Ray task (1 CPU). Without ``address`` (and no Ray already
  initialised in this process) a local Ray instance is started on this machine (on the
  loopback, with Ray's usage statistics off unless ``RAY_USAGE_STATS_ENABLED`` says
  otherwise) and shut down afterwards; ``address="auto"`` joins the cluster started by
  ``ray start --head`` on this machine, ``address="HOST:PORT"`` another head (refused at
  once when nothing listens there). An already initialised Ray
  (``ray.init(...)`` by the caller, as the tests do) is used as it is and left running.
  Every machine of a cluster needs the project installed (``pip install -e ".[ray]"``).
  Ray is an optional extra: without it, ``open_backend("ray")`` raises
  :class:`BackendError` saying how to install it.

Ctrl-C: the KeyboardInterrupt reaches the caller's loop; leaving the ``with`` block stops
what is still running (``Pool.terminate``; a Ray this backend initialised, local or a
joined cluster, is shut down: the driver's job ends and Ray stops its tasks; in a Ray
the caller initialised, our tasks get ``ray.cancel(force=True)`` and Ray keeps
running), so the caller keeps the results it had received.
"""

from __future__ import annotations

import importlib
import multiprocessing
import os
import signal
import socket
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Sequence
from types import ModuleType
from typing import Any, Literal

BackendName = Literal["local", "ray"]
BACKENDS: tuple[str, ...] = ("local", "ray")
RAY_INSTALL_HINT = 'pip install -e ".[ray]"  (or: pip install "ray==2.60.0")'


class BackendError(RuntimeError):
    """A backend cannot be used (Ray missing, a cluster address that does not answer)."""


class Backend(ABC):
    """Runs ``function(item)`` for every item; see the module docstring."""

    name: str = ""

    @abstractmethod
    def imap_unordered(
        self, function: Callable[[Any], Any], items: Sequence[Any]
    ) -> Iterator[tuple[int, Any]]:
        """Yield ``(index, function(items[index]))`` for every item, as each finishes."""

    @abstractmethod
    def close(self) -> None:
        """Stop whatever is still running and release the workers (idempotent)."""

    def __enter__(self) -> Backend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def run_job(function: Callable[[Any], Any], item: Any) -> Any:
    """``function(item)`` with BLAS limited to one thread (every backend runs jobs so)."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return function(item)


class SerialBackend(Backend):
    """Every job in this process, in input order."""

    name = "local"

    def imap_unordered(self, function, items):
        for index, item in enumerate(items):
            yield index, run_job(function, item)

    def close(self) -> None:
        pass  # nothing runs outside the caller's loop


def _ignore_sigint() -> None:
    """Pool worker initializer: Ctrl-C is the parent's to handle (it stops the pool)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _indexed(job: tuple[Callable[[Any], Any], int, Any]) -> tuple[int, Any]:
    function, index, item = job
    return index, run_job(function, item)


def _call(function: Callable[[Any], Any], item: Any) -> Any:
    """One Ray task: ``function(item)`` (any picklable callable, builtins too)."""
    return run_job(function, item)


class PoolBackend(Backend):
    """A ``multiprocessing.Pool`` of ``jobs`` worker processes (created on first use)."""

    name = "local"

    def __init__(self, jobs: int) -> None:
        self.jobs = int(jobs)
        self._pool: Any = None

    def imap_unordered(self, function, items):
        if not items:
            return
        if self._pool is None:
            self._pool = multiprocessing.Pool(
                min(self.jobs, len(items)), initializer=_ignore_sigint
            )
        jobs = [(function, index, item) for index, item in enumerate(items)]
        yield from self._pool.imap_unordered(_indexed, jobs)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.terminate()
            self._pool.join()
            self._pool = None


def import_ray() -> ModuleType:
    """The ``ray`` module, or a :class:`BackendError` saying how to install it."""
    try:
        return importlib.import_module("ray")
    except ImportError:
        raise BackendError(
            f"the ray backend needs Ray, which is not installed: {RAY_INSTALL_HINT}"
        ) from None


def _check_reachable(address: str | None, timeout: float = 5.0) -> None:
    """A BackendError at once when nothing listens at a ``HOST:PORT`` address (Ray itself
    retries for minutes); ``None``, ``"auto"`` and ``ray://`` addresses are Ray's to check."""
    if address is None or address == "auto" or "://" in address:
        return
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise BackendError(f"Ray address must be 'auto' or HOST:PORT, got {address!r}")
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as exc:
        raise BackendError(
            f"nothing answers at the Ray address {address!r} ({exc}); start the head there "
            "with `ray start --head --port=PORT`, or use --address auto on the head"
        ) from None


class RayBackend(Backend):
    """Each job a Ray task with ``cpus_per_job`` CPUs (see the module docstring)."""

    name = "ray"

    def __init__(self, address: str | None = None, cpus_per_job: float = 1.0) -> None:
        self.ray = import_ray()
        self.address = address
        self.cpus_per_job = float(cpus_per_job)
        self._owned = False
        self._pending: list[Any] = []
        if not self.ray.is_initialized():
            _check_reachable(address)
            try:
                # a local instance talks over the loopback only, and reports no usage
                # statistics unless the user asked for them
                local = {} if address else {"_node_ip_address": "127.0.0.1"}
                os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
                self.ray.init(
                    address=address, include_dashboard=False, configure_logging=False, **local
                )
            except (ConnectionError, RuntimeError, ValueError) as exc:
                where = f"the Ray cluster at {address!r}" if address else "a local Ray instance"
                raise BackendError(f"cannot start or join {where}: {exc}") from None
            self._owned = True

    def cluster_cpus(self) -> float:
        """CPUs the cluster offers (all nodes)."""
        return float(self.ray.cluster_resources().get("CPU", 0.0))

    def imap_unordered(self, function, items):
        remote = self.ray.remote(num_cpus=self.cpus_per_job, max_retries=0)(_call)
        index_of = {}
        for index, item in enumerate(items):
            index_of[remote.remote(function, item)] = index
        self._pending = list(index_of)
        while self._pending:
            # a short timeout: Python runs its SIGINT handler between the waits only
            done, self._pending = self.ray.wait(self._pending, num_returns=1, timeout=0.2)
            for ref in done:
                yield index_of[ref], self.ray.get(ref)

    def close(self) -> None:
        pending, self._pending = self._pending, []
        if self._owned:
            # a Ray we initialised (a local instance, or a cluster we joined as a
            # driver): shutting down ends this driver's job, and Ray stops its tasks.
            # Cancelling the thousands still queued one by one first raced the replies
            # of the running ones: Ray aborted ("Tried to complete task that was not
            # pending", exit 1 instead of 130 on Ctrl-C;
            # test_ctrl_c_with_the_ray_backend_keeps_the_finished_runs)
            if self.ray.is_initialized():
                self.ray.shutdown()
            self._owned = False
            return
        if self.ray.is_initialized():  # the caller's Ray keeps running: stop our tasks
            for ref in pending:
                self.ray.cancel(ref, force=True)


def open_backend(name: str = "local", *, jobs: int = 1, address: str | None = None) -> Backend:
    """The backend called ``name`` (``"local"`` with ``jobs`` processes, or ``"ray"``
    at ``address``); a ValueError for an unknown name or an address without Ray."""
    if name not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {name!r}")
    if name == "local":
        if address is not None:
            raise ValueError("address is for the ray backend (--backend ray)")
        if not (isinstance(jobs, int) and jobs >= 1):
            raise ValueError(f"jobs must be a whole number >= 1, got {jobs!r}")
        return SerialBackend() if jobs == 1 else PoolBackend(jobs)
    return RayBackend(address)
