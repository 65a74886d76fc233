"""`rndf soak`: load and abuse against a running stack, bounded in count and time, loopback only.

* `clients` concurrent RelationClients x `solves` solves each, on recorded demo clouds (each
  solve's a little moved, so that none is answered from a cache): every reply must come back
  and carry its own request id (none lost, none mixed up);
* `malformed` garbage or truncated payloads spread over every queryable: each must be answered
  INVALID_ARGUMENT, and every service must still answer its health check afterwards.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from tqdm import tqdm

from rndf_client.client import RelationClient
from rndf_protocol import RndfError, decode, encode, keys
from rndf_protocol.messages import REQUEST_TYPES, ErrorReply, HealthReply, HealthRequest
from rndf_protocol.transport import SessionConfig, call


def _load(config: SessionConfig, task: str, clouds: dict, clients: int, solves: int, stop_at: float) -> dict:
    latencies: list[float] = []
    errors: list[str] = []
    mixed = 0

    def one_client(index: int) -> None:
        nonlocal mixed
        with RelationClient(config, timeout=300) as client:
            for k in range(solves):
                if time.monotonic() > stop_at:
                    return
                request_id = f"soak-{index}-{k}"
                # each solve's clouds moved by up to 10 um: new content, so the descriptor
                # service's latent cache does not answer (a robot sends new clouds every time)
                rng = np.random.default_rng([index, k])
                fresh = {role: pts + rng.uniform(-1e-5, 1e-5, pts.shape).astype(pts.dtype) for role, pts in clouds.items()}
                start = time.perf_counter()
                try:
                    reply = client.solve(task, fresh, request_id=request_id)
                except RndfError as exc:
                    errors.append(str(exc))
                    continue
                latencies.append(time.perf_counter() - start)
                mixed += reply.request_id != request_id

    with ThreadPoolExecutor(clients) as pool:
        list(tqdm(pool.map(one_client, range(clients)), total=clients, desc=f"{clients} clients x {solves} solves"))
    return {
        "requested": clients * solves,
        "answered": len(latencies),
        "errors": len(errors),
        "mixed_up": mixed,
        "p50_s": float(np.median(latencies)) if latencies else None,
        "p95_s": float(np.percentile(latencies, 95)) if latencies else None,
        "first_errors": errors[:3],
    }


def _malformed(session, count: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    good = encode(HealthRequest())
    per_verb = -(-count // len(REQUEST_TYPES))  # at least `count` in all
    sent = answered = wrong = 0
    for verb in tqdm(REQUEST_TYPES, desc="malformed payloads"):
        for k in range(per_verb):
            payload = (
                good[: int(rng.integers(0, len(good)))]
                if k % 3 == 0
                else bytes(rng.integers(0, 256, int(rng.integers(0, 400)), dtype=np.uint8))
            )
            replies = list(session.get(f"{keys.PREFIX}/{verb}", payload=payload, timeout=10))
            sent += 1
            answered += len(replies) == 1
            ok = replies and replies[0].err is not None and decode(replies[0].err.payload.to_bytes(), ErrorReply).code == "INVALID_ARGUMENT"
            wrong += not ok
    return {"sent": sent, "answered": answered, "not_invalid_argument": wrong}


def soak(
    endpoint: str,
    task: str,
    clouds: dict[str, np.ndarray],
    clients: int = 8,
    solves: int = 50,
    malformed: int = 1000,
    deadline_s: float = 3600.0,
) -> dict:
    config = SessionConfig(connect=(endpoint,))
    load = _load(config, task, clouds, clients, solves, time.monotonic() + deadline_s)
    with RelationClient(config) as client:
        garbage = _malformed(client.session, malformed)
        healthy = {s: call(client.session, keys.health(s), HealthRequest(), HealthReply, 10).ok for s in keys.SERVICES}
    return {"solves": load, "malformed": garbage, "healthy_after": healthy}


def throughput(
    task: str, clouds: dict[str, np.ndarray], replicas: tuple[int, ...] = (1, 2), clients: tuple[int, ...] = (1, 4, 8), solves: int = 2
) -> dict:
    """Solves per second through RelationClient over Zenoh with 1, 4, 8 concurrent clients, each
    against a fresh local stack (descriptor + solver) with 1 and 2 descriptor replicas, warmed
    by one solve per replica first."""
    import socket
    import tempfile
    from pathlib import Path

    from rndf_client.launcher import Launcher

    rows = []
    for n in replicas:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        launcher = Launcher(
            port=port, only=["descriptor", "solver"], replicas={"descriptor": n}, log_dir=Path(tempfile.mkdtemp(prefix="rndf-tp-"))
        )
        launcher.start()
        try:
            config = SessionConfig(connect=(launcher.endpoint,))
            # untimed: each replica's first solve pays torch's one-time start-up (~2 s), which a
            # running stack has paid; the solver spreads these n over the n replicas
            _load(config, task, clouds, 1, n, time.monotonic() + 3600)
            for c in clients:
                start = time.perf_counter()
                load = _load(config, task, clouds, c, solves, time.monotonic() + 3600)
                wall = time.perf_counter() - start
                rows.append({"descriptor_replicas": n, "clients": c, "solves_per_s": load["answered"] / wall, **load})
        finally:
            launcher.stop()
    return {"task": task, "solves_per_client": solves, "rows": rows}
