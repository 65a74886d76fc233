"""`rndf bench`: solve latency and success with the default search and with the reference
settings (10 starts x 500 query points x 650 Adam steps per stage), on the same trials, in one
run (solver and descriptor cores in this process, so the figures are the compute, not the
network)."""

from __future__ import annotations

import resource
import time

import numpy as np

from rndf_sim.evaluate import run_trials


def bench(task: str, trials: int, seed: int = 0, task_dir: str = "", device: str = "cpu") -> dict:
    from pathlib import Path

    from rndf_descriptor.core import DescriptorCore
    from rndf_descriptor.localize import LocalizeConfig
    from rndf_solver.core import SHIPPED_TASKS, SolverCore

    out: dict = {}
    for name, search in (("default", LocalizeConfig()), ("reference", LocalizeConfig.reference())):
        core = SolverCore(DescriptorCore(device=device, search=search), Path(task_dir).expanduser() if task_dir else SHIPPED_TASKS)
        latencies: list[float] = []

        def timed(req, core=core, latencies=latencies):
            start = time.perf_counter()
            reply = core.solve(req)
            latencies.append(time.perf_counter() - start)
            return reply

        result = run_trials(task, "upright", trials, seed, timed)
        out[name] = {
            "p50_s": float(np.percentile(latencies, 50)),
            "p95_s": float(np.percentile(latencies, 95)),
            "success_rate": result["success_rate"],
            "trials": trials,
        }
    out["speedup"] = out["reference"]["p50_s"] / out["default"]["p50_s"]
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    out["task"] = task
    out["device"] = device
    return out
