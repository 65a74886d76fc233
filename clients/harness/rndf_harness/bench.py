"""`rndf bench`: solve latency and success with the default search and with the reference
settings (10 starts x 500 query points x 650 Adam steps per stage), on the same trials, in one
run (solver and descriptor cores in this process, the searches in the descriptor service's
worker processes as the service runs them, so the figures are the compute, not the network)."""

from __future__ import annotations

import resource
import time
from pathlib import Path

import numpy as np

from rndf_harness.evaluate import run_trials


def _cpu_ticks() -> tuple[int, int] | None:
    """(steal, total) CPU ticks since boot from /proc/stat, or None off Linux. On a shared VM the
    hypervisor lends this machine's cores elsewhere at times, and a solve then takes longer
    with no change in the code: the share of steal during a half says how far to trust it."""
    try:
        fields = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:9]]
    except (OSError, ValueError):
        return None
    return fields[7], sum(fields)


def bench(task: str, trials: int, seed: int = 0, task_dir: str = "", device: str = "cpu") -> dict:
    import torch

    from rndf_descriptor.config import DescriptorConfig
    from rndf_descriptor.core import DescriptorCore
    from rndf_descriptor.localize import LocalizeConfig
    from rndf_solver.core import SHIPPED_TASKS, SolverCore

    service = DescriptorConfig()
    torch.set_num_threads(service.threads)  # as the descriptor service computes, in its worker processes too

    tasks = Path(task_dir).expanduser() if task_dir else SHIPPED_TASKS
    out: dict = {}
    warmed = False
    for name, search in (("default", LocalizeConfig()), ("reference", LocalizeConfig.reference())):
        descriptor = DescriptorCore(device=device, search=search, processes=service.processes)
        descriptor.wait_ready()
        core = SolverCore(descriptor, tasks)
        latencies: list[float] = []

        def timed(req, core=core, latencies=latencies):
            nonlocal warmed
            if not warmed:  # a process's first solve pays torch's one-time start-up (~2 s); a running service has paid it
                # on a core of its own: this one would keep the clouds' latents and time the solve without encoding
                SolverCore(DescriptorCore(device=device), tasks).solve(req)
                warmed = True
            start = time.perf_counter()
            reply = core.solve(req)
            latencies.append(time.perf_counter() - start)
            return reply

        ticks = _cpu_ticks()
        result = run_trials(task, "upright", trials, seed, timed)
        after = _cpu_ticks()
        descriptor.close()
        out[name] = {
            "p50_s": float(np.percentile(latencies, 50)),
            "p95_s": float(np.percentile(latencies, 95)),
            "success_rate": result["success_rate"],
            "trials": trials,
        }
        if ticks and after and after[1] > ticks[1]:
            out[name]["cpu_steal_share"] = (after[0] - ticks[0]) / (after[1] - ticks[1])
    out["speedup"] = out["reference"]["p50_s"] / out["default"]["p50_s"]
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    # the largest of the worker processes (the service runs `processes` of them beside itself)
    out["worker_peak_rss_mb"] = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    out["processes"] = service.processes
    out["task"] = task
    out["device"] = device
    return out
