"""Dask sessions for the certifier's coarse tasks: proof subtrees, grid chunks, statistical samples, NLP starts.

A check cuts its work into a fixed list of tasks (the list depends on the problem and the
budgets, never on the cluster) and calls ``run_tasks(session, fn, barrier, items)``: without a
session every task runs here, in order, with no Dask imported; with one, each task is
``fn(barrier, item)`` on a worker, and the results come back in task order.  The checks combine
them in that order, so the verdict, the counts and the counterexamples do not depend on the
number of workers.

A task receives the barrier as bytes (cloudpickle inside CasADi's pickle context: CasADi SX
graphs pickle only there) and a worker unpickles each barrier once (keyed by the bytes'
sha256).  The functions a task runs are named by module, so every worker needs this package
importable (the same environment), and a user system's module on its path.

Clusters (``ClusterSpec``): a local one (``workers`` processes, one thread each), an existing
scheduler by address (``tcp://host:8786``), or any ``distributed`` cluster object, for example
``dask_jobqueue.SLURMCluster`` (docs/distributed.md).  Dask is an optional extra
(``pip install .[dask]``), imported only when a session opens.
"""

from __future__ import annotations

import hashlib
import logging
import pickle
import re
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import casadi as ca

from pcbf_verify.errors import InputError

CONNECT_SECONDS = 5.0  # an unreachable scheduler is an input error after this long, not a hang
WORKER_WAIT_SECONDS = 20.0  # a reachable scheduler with no worker: an input error after this long
ADDRESS = re.compile(r"^(tcp|tls|ucx|ws|wss)://(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9][A-Za-z0-9.\-_]*):(\d{1,5})$")
MAX_CACHED_BARRIERS = 4
_BARRIERS: dict[str, Any] = {}  # per worker process: sha256 of the bytes -> barrier (insertion order)


def check_address(address: str) -> str:
    """Return a scheduler address of the form protocol://host:port, or raise InputError with one line."""
    text = str(address).strip()
    match = ADDRESS.match(text)
    if match is None or not 0 < int(match.group(3)) < 65536:
        raise InputError(f"--scheduler {address!r} is not a scheduler address: expected protocol://host:port, e.g. "
                         "tcp://127.0.0.1:8786")
    return text


@dataclass(frozen=True)
class ClusterSpec:
    """Where the tasks run: ``workers`` local processes, a ``scheduler`` address, or a ``cluster`` object."""

    workers: int | None = None
    scheduler: str | None = None
    cluster: Any = None  # a distributed cluster object (LocalCluster, dask_jobqueue.SLURMCluster, ...), not owned

    def validate(self) -> None:
        """Raise InputError with one line for a spec that cannot open a session."""
        given = [self.workers is not None, self.scheduler is not None, self.cluster is not None]
        if sum(given) > 1:
            raise InputError("--workers and --scheduler exclude each other: --workers starts a local cluster, "
                             "--scheduler uses an existing one")
        if self.workers is not None and (isinstance(self.workers, bool) or not isinstance(self.workers, int)
                                         or self.workers < 1):
            raise InputError(f"--workers must be an integer >= 1, got {self.workers!r}")
        if self.scheduler is not None:
            check_address(self.scheduler)

    @property
    def distributed(self) -> bool:
        """Whether the spec asks for Dask at all (an empty spec runs everything in-process)."""
        return self.workers is not None or self.scheduler is not None or self.cluster is not None


def pack_barrier(barrier) -> bytes:
    """The barrier as bytes a worker can unpickle (CasADi graphs pickle only inside its pickle context)."""
    import cloudpickle  # noqa: PLC0415  (comes with the dask extra)

    with ca.global_pickle_context():
        return cloudpickle.dumps(barrier)


def barrier_from_bytes(data: bytes):
    """The barrier of ``pack_barrier``'s bytes, unpickled once per process."""
    key = hashlib.sha256(data).hexdigest()
    if key not in _BARRIERS:
        while len(_BARRIERS) >= MAX_CACHED_BARRIERS:  # a long-lived worker serves many runs: keep the latest few
            _BARRIERS.pop(next(iter(_BARRIERS)))
        with ca.global_unpickle_context():
            _BARRIERS[key] = pickle.loads(data)  # bytes this run packed itself, never a file from outside
    return _BARRIERS[key]


def _remote(fn: Callable, data: bytes, item: Any) -> Any:
    return fn(barrier_from_bytes(data), item)


class Session:
    """One Dask client for a certification run: ``map`` runs tasks and returns their results in task order."""

    def __init__(self, client, description: str):
        self.client = client
        self.description = description
        self._shared: dict[int, tuple[Any, Any]] = {}  # id(barrier) -> (barrier, its scattered bytes)

    @property
    def workers(self) -> int:
        """The number of workers the scheduler knows now."""
        return len(self.client.scheduler_info().get("workers", {}))

    def _data(self, barrier):
        entry = self._shared.get(id(barrier))
        if entry is None or entry[0] is not barrier:
            entry = (barrier, self.client.scatter(pack_barrier(barrier), broadcast=True))
            self._shared[id(barrier)] = entry
        return entry[1]

    def map(self, fn: Callable, barrier, items: Sequence) -> list:
        """``fn(barrier, item)`` for each item on the cluster, results in the order of ``items``."""
        data = self._data(barrier)
        futures = [self.client.submit(_remote, fn, data, item, pure=False) for item in items]
        return self.client.gather(futures)


def run_tasks(session: Session | None, fn: Callable, barrier, items: Sequence) -> list:
    """``fn(barrier, item)`` for each item: here and in order without a session, else on its cluster."""
    if session is None:
        return [fn(barrier, item) for item in items]
    return session.map(fn, barrier, items)


def _import_distributed():
    try:
        import distributed  # noqa: PLC0415  (optional extra, imported on use)
    except ImportError:
        raise InputError("--workers and --scheduler need Dask: pip install 'pcbf-verify[dask]' "
                         "(dask and distributed)") from None
    return distributed


def _connect(distributed, spec: ClusterSpec):
    """(client, owned cluster or None, description) for the spec; unreachable schedulers fail fast."""
    if spec.cluster is not None:
        return distributed.Client(spec.cluster), None, f"cluster {type(spec.cluster).__name__}"
    if spec.scheduler is None:
        cluster = distributed.LocalCluster(n_workers=int(spec.workers), threads_per_worker=1, processes=True,
                                           dashboard_address=":0", silence_logs=logging.ERROR)
        return distributed.Client(cluster), cluster, f"local cluster of {spec.workers} worker processes"
    address = check_address(spec.scheduler)
    try:
        client = distributed.Client(address, timeout=CONNECT_SECONDS)
    except (OSError, TimeoutError) as exc:
        raise InputError(f"cannot reach the Dask scheduler at {address} within {CONNECT_SECONDS:g} s "
                         f"({type(exc).__name__})") from None
    except Exception as exc:  # noqa: BLE001 - the connection only: any failure is the address's
        raise _unusable(address, exc) from None
    try:
        client.wait_for_workers(1, timeout=WORKER_WAIT_SECONDS)
    except (OSError, TimeoutError):
        client.close()
        raise InputError(f"the Dask scheduler at {address} has no worker after {WORKER_WAIT_SECONDS:g} s") from None
    except Exception as exc:  # noqa: BLE001
        client.close()
        raise _unusable(address, exc) from None
    return client, None, f"scheduler {address}"


def _unusable(address: str, exc: Exception) -> InputError:
    """A scheduler address that answers but cannot be used, as one line.

    Something else listening on the port (a web server: Dask reads its reply as a frame of exabytes and
    raises MemoryError), or tls:// without a TLS configuration (TypeError), fails inside distributed's
    handshake, not with an OSError.
    """
    what = " ".join(f"{type(exc).__name__}: {exc}".split())[:160]
    return InputError(f"cannot use the Dask scheduler at {address}: the handshake failed ({what}); is a Dask "
                      "scheduler listening there, with this protocol?")


@contextmanager
def open_session(spec: ClusterSpec | None) -> Iterator[Session | None]:
    """A Session for the spec (None, and no Dask imported, when the spec asks for none); closed on exit."""
    if spec is None or not spec.distributed:
        yield None
        return
    spec.validate()
    distributed = _import_distributed()
    client, cluster, description = _connect(distributed, spec)
    try:
        yield Session(client, description)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
