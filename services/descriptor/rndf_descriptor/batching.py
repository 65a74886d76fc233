"""Micro-batching: concurrent encode/descriptor requests that arrive within a short wait run as
one forward pass (clouds are all density-normalised to the same size, and every job of a service
has as many latent hypotheses, so they stack). Batches run in a pool, one per model, so a batch
does not wait for another (a solve encodes A and B at once: one after the other, A's search
waited for B's encoding)."""

from __future__ import annotations

import queue
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import torch
from torch import Tensor

from rndf_descriptor.model import NDF, Latent


@dataclass
class _Job:
    model: NDF
    hypotheses: Tensor  # (K, P, 3): `density.cloud_hypotheses`
    fit_points: Tensor  # (M, 3)
    queries: Tensor | None  # (1, T, 3) or None for encode only
    future: Future


class Batcher:
    def __init__(self, max_wait_s: float = 0.004, max_batch: int = 16) -> None:
        self.max_wait_s = max_wait_s
        self.max_batch = max_batch
        self._jobs: queue.Queue[_Job] = queue.Queue()
        self.batches_run = 0
        self.largest_batch = 0
        self._counts = threading.Lock()
        self._pool = ThreadPoolExecutor(4, thread_name_prefix="ndf-batch")
        threading.Thread(target=self._loop, daemon=True, name="ndf-batcher").start()

    def submit(self, model: NDF, hypotheses: Tensor, fit_points: Tensor, queries: Tensor | None = None) -> tuple[Latent, Tensor | None]:
        job = _Job(model, hypotheses, fit_points, queries, Future())
        self._jobs.put(job)
        return job.future.result()

    def _loop(self) -> None:
        while True:
            batch = [self._jobs.get()]
            try:
                while len(batch) < self.max_batch:
                    batch.append(self._jobs.get(timeout=self.max_wait_s))
            except queue.Empty:
                pass
            for model in {id(j.model): j.model for j in batch}.values():
                self._pool.submit(self._run, [j for j in batch if j.model is model])

    @torch.no_grad()
    def _run(self, jobs: list[_Job]) -> None:
        try:
            model = jobs[0].model
            latent = model.encode_best(torch.stack([j.hypotheses for j in jobs]), torch.stack([j.fit_points for j in jobs]))
            with self._counts:
                self.batches_run += 1
                self.largest_batch = max(self.largest_batch, len(jobs))
            with_q = [i for i, j in enumerate(jobs) if j.queries is not None]
            desc: dict[int, Tensor] = {}
            if with_q:
                longest = max(jobs[i].queries.shape[1] for i in with_q)
                padded = torch.cat([_pad(jobs[i].queries, longest) for i in with_q])
                sub = Latent(latent.z[with_q], latent.centre[with_q])
                out = model.descriptors(sub, padded)
                desc = {i: out[k : k + 1, : jobs[i].queries.shape[1]] for k, i in enumerate(with_q)}
            for i, j in enumerate(jobs):
                j.future.set_result((Latent(latent.z[i : i + 1], latent.centre[i : i + 1]), desc.get(i)))
        except Exception as exc:  # hand the failure to every waiting caller, keep the loop alive
            for j in jobs:
                if not j.future.done():
                    j.future.set_exception(exc)


def _pad(q: Tensor, length: int) -> Tensor:
    if q.shape[1] == length:
        return q
    return torch.cat([q, q[:, :1].expand(-1, length - q.shape[1], -1)], 1)
