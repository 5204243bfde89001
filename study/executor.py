"""Where parallel work runs: a local process pool (the default) or a Ray cluster.

Both are :class:`concurrent.futures.Executor`s, so dataset generation
(:func:`oracle.dataset.generate`) and the study's training sweep submit work the same way
whichever runs it. Results never depend on the executor: every dataset attempt and every
training run is seeded by its own key, not by where or when it runs.

Ray: ``local_executor("ray")`` starts a private Ray instance on this machine;
``address="HOST:PORT"`` (or ``"auto"``) connects to a running cluster and ships this
project's packages to it (``runtime_env.py_modules``). Every node needs the pinned
dependencies (``requirements.lock``) installed, and a training sweep's output directory
must be on a filesystem that every node sees.
"""

from __future__ import annotations

import os
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from multiprocessing import get_context
from typing import Any, Callable

EXECUTORS = ("local", "ray")
#: times Ray reruns a task whose worker died (killed, lost node); safe because a task's result
#: depends only on its arguments (a dataset attempt's seed; a training run resumes its checkpoint).
#: An exception the task raises is not retried: it would raise again.
WORKER_RETRIES = 3


class RayExecutor(Executor):
    """The ``concurrent.futures`` interface over Ray tasks, one CPU each."""

    def __init__(self, address: str | None = None, num_cpus: int | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise ValueError("--executor ray needs the ray package: pip install 'ray[default]'") from None
        self._ray = ray
        self._owns = not ray.is_initialized()
        if self._owns:
            os.environ.setdefault("RAY_AUTH_MODE", "disabled")  # a private instance needs no token
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                      "configure_logging": False}
            if address and address != "auto":
                _check_reachable(address)
            try:
                if address:
                    import infra
                    import neural
                    import oracle
                    import stl
                    import study

                    ray.init(address=address, runtime_env={"py_modules": [stl, oracle, neural, study, infra]}, **kwargs)
                else:
                    ray.init(num_cpus=num_cpus, **kwargs)
            except (ConnectionError, RuntimeError, ValueError) as e:
                where = f"the Ray cluster at {address}" if address else "a local Ray instance"
                raise ValueError(f"cannot start or reach {where}: {str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
        self._remotes: dict[Callable[..., Any], Any] = {}

    @property
    def cpus(self) -> int:
        """CPUs the cluster offers (how many tasks to keep in flight)."""
        return max(1, int(self._ray.cluster_resources().get("CPU", 1)))

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future:
        """Run ``fn(*args, **kwargs)`` as a Ray task; ``fn`` must be a module-level function."""
        remote = self._remotes.get(fn)
        if remote is None:
            remote = self._remotes[fn] = self._ray.remote(num_cpus=1, max_retries=WORKER_RETRIES)(fn)
        return remote.remote(*args, **kwargs).future()

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        if self._owns and self._ray.is_initialized():
            self._ray.shutdown()


def _check_reachable(address: str, timeout: float = 5.0) -> None:
    """Fail fast on a wrong HOST:PORT (Ray itself retries for minutes)."""
    import socket

    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"--address must be HOST:PORT or auto, got {address!r}")
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as e:
        raise ValueError(f"cannot reach the Ray cluster at {address}: {e.strerror or type(e).__name__}") from None


def make_executor(kind: str, workers: int | None = None, address: str | None = None) -> Executor:
    """A local process pool of ``workers`` (spawned: no forked torch/CasADi state) or Ray.

    ``workers`` caps a local pool; for Ray it is the CPUs of a private instance (ignored
    with ``address``, where the cluster decides).
    """
    if kind not in EXECUTORS:
        raise ValueError(f"unknown executor {kind!r}; choose from {', '.join(EXECUTORS)}")
    if workers is not None and workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if kind == "ray":
        return RayExecutor(address=address, num_cpus=None if address else workers)
    if address:
        raise ValueError("--address needs --executor ray")
    return ProcessPoolExecutor(max_workers=workers or os.cpu_count() or 1, mp_context=get_context("spawn"))


def executor_width(executor: Executor, default: int) -> int:
    """How many tasks an executor runs at once (Ray: the cluster's CPUs)."""
    if isinstance(executor, RayExecutor):
        return executor.cpus
    return getattr(executor, "_max_workers", default)
