"""Worker processes for the descriptor service's searches and refinement parts.

Why processes and not threads: a solve's two search stages, run in two threads of one process,
serialise on the GIL. Each search is hundreds of small torch ops, torch releases the GIL in
every one, and the handover costs more than the op (measured on 2 cores, one torch thread
each, saved bowl scenes: a stage alone 0.27 s; two at once 0.38 s each in two threads of one
process, 0.325 s each in two processes; docs/DESIGN.md "Localisation").
Each worker holds its own `DescriptorCore` (the same weights and settings, computing in-thread),
and returns the latent it searched on so that the service's refinement need not encode again.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import TYPE_CHECKING

import numpy as np

from rndf_protocol.errors import Unavailable
from rndf_protocol.messages import LocalizeReply, LocalizeRequest

if TYPE_CHECKING:
    from rndf_descriptor.core import DescriptorCore, RefinePart

_core: DescriptorCore | None = None  # the worker's own, made by `_start`


def _start(settings: dict, threads: int, parent: int) -> None:
    import torch

    from rndf_descriptor.core import DescriptorCore

    global _core
    threading.Thread(target=_exit_with, args=(parent,), daemon=True, name="exit-with-parent").start()
    torch.set_num_threads(threads)
    _core = DescriptorCore(**settings)
    if _core.categories:  # warmed before it takes its first task (without weights every request is refused anyway)
        _warm_up()


def _exit_with(parent: int) -> None:
    """A worker outlives a service killed outright (SIGKILL, the OOM killer): its pipes stay open,
    since every worker holds both ends of the pool's queue. So it watches for being orphaned."""
    while os.getppid() == parent:
        time.sleep(1.0)
    os._exit(0)


def _warm_up() -> None:
    """One small search on a synthetic cloud: a process's first torch calls cost seconds, and a
    running service should not pay them in its first request."""
    category = _core.categories[0]
    rng = np.random.default_rng(0)
    sphere = rng.normal(size=(600, 3))
    cloud = 0.05 * sphere / np.linalg.norm(sphere, axis=1, keepdims=True)
    queries = rng.normal(0.0, 0.03, (64, 3))
    target = _core.latent(category, cloud, queries)[2][0].cpu().numpy()
    _core.search(LocalizeRequest(category, cloud, queries, target))


def _search(req: LocalizeRequest, key: tuple[str, str]) -> tuple[LocalizeReply, np.ndarray, np.ndarray, np.ndarray]:
    reply, latent, fit_points = _core.search(req, key)  # validated by the service before it was passed on
    return reply, latent.z.cpu().numpy(), latent.centre.cpu().numpy(), fit_points.cpu().numpy()


def _refine_part(part: RefinePart) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return _core.refine_part(part)


class WorkerPool:
    """`processes` spawned workers (spawn, not fork: a forked torch with live OpenMP threads can
    deadlock), warmed up as they start. A worker that dies (killed, out of memory) breaks the
    pool: the call that saw it gets Unavailable and the next call gets a fresh pool."""

    def __init__(self, processes: int, settings: dict, threads: int) -> None:
        if processes < 1:
            raise ValueError(f"processes: must be at least 1, got {processes}")
        self.processes = processes
        self._initargs = (settings, threads, os.getpid())
        self._lock = threading.Lock()
        self._executor: ProcessPoolExecutor | None = None
        self._renew()

    def _renew(self) -> None:
        self._executor = ProcessPoolExecutor(
            self.processes, mp_context=multiprocessing.get_context("spawn"), initializer=_start, initargs=self._initargs
        )
        # submitted at once, so that every worker starts now (they start on demand and warm up
        # in `_start`, before their first task)
        self._warm = [(self._executor, self._executor.submit(os.getpid)) for _ in range(self.processes)]

    def wait_ready(self, timeout: float = 120.0) -> None:
        """Block until the start-up tasks are answered: at least one worker is warm, and a worker
        still starting takes no task before it is."""
        for job in self._warm:
            self._result(job, timeout)

    def _submit(self, fn, *args) -> tuple[ProcessPoolExecutor, Future]:
        with self._lock:
            if self._executor is None:
                raise Unavailable("the descriptor workers were shut down")
            return self._executor, self._executor.submit(fn, *args)

    def _result(self, job: tuple[ProcessPoolExecutor, Future], timeout: float | None = None):
        executor, future = job
        try:
            return future.result(timeout)
        except BrokenProcessPool:
            with self._lock:
                if self._executor is executor:  # the first to see it renews the pool
                    executor.shutdown(wait=False, cancel_futures=True)
                    self._renew()
            raise Unavailable("a descriptor worker process died (killed or out of memory); the workers were restarted: retry") from None

    def search(self, req: LocalizeRequest, key: tuple[str, str]) -> tuple[LocalizeReply, np.ndarray, np.ndarray, np.ndarray]:
        """A validated request and its cloud's key -> the reply, and the latent (z, centre) and
        fit points the worker searched on."""
        return self._result(self._submit(_search, req, key))

    def refine_parts(self, parts: list[RefinePart]) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        jobs = [self._submit(_refine_part, part) for part in parts]
        return [self._result(job) for job in jobs]

    def pids(self) -> list[int]:
        with self._lock:
            return [] if self._executor is None else list(self._executor._processes)

    def close(self) -> None:
        with self._lock:
            executor, self._executor = self._executor, None
        if executor is not None:
            executor.shutdown(wait=True, cancel_futures=True)
