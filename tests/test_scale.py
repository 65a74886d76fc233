"""Scale-out: two descriptor replicas both do the work of one caller's requests (Zenoh alone
hands every query for a shared key to the same replica; the Balancer spreads them), and one
solve's calls stay on one replica, where the clouds it localised are held."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from conftest import free_port

from rndf_client.launcher import Launcher
from rndf_protocol.demos import load_demos
from rndf_protocol.messages import DescriptorsReply, DescriptorsRequest, EnergyTerm, LocalizeRequest, RefineRequest
from rndf_protocol.transport import Balancer, SessionConfig, live_services, open_session
from rndf_solver.backend import ZenohDescriptor

DEMOS = Path(__file__).resolve().parents[1] / "services" / "solver" / "rndf_solver" / "demos" / "bowl_on_mug"


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / 100  # utime + stime, in clock ticks of 10 ms


def test_two_descriptor_replicas_share_the_load(tmp_path):
    launcher = Launcher(port=free_port(), only=["descriptor"], replicas={"descriptor": 2}, log_dir=tmp_path)
    launcher.start()
    try:
        pids = [c.proc.pid for c in launcher.children]
        session = open_session(SessionConfig(connect=(launcher.endpoint,)))
        assert sum(s == "descriptor" for s, _ in live_services(session)) == 2
        demo = load_demos(DEMOS)[2][0]
        queries = np.random.default_rng(0).normal(0, 0.05, (20000, 3)) + demo.cloud_A.mean(0)
        balancer = Balancer(session, "descriptor")
        before = [_cpu_s(p) for p in pids]

        def one(_):
            return balancer.call("descriptors", DescriptorsRequest("mug", demo.cloud_A, queries), DescriptorsReply, 120)

        with ThreadPoolExecutor(2) as pool:
            replies = list(pool.map(one, range(8)))
        assert all(r.descriptors.shape == (20000, 640) for r in replies)
        work = [_cpu_s(p) - b for p, b in zip(pids, before, strict=True)]
        assert min(work) > 0.25 * sum(work), f"one replica did nearly all the work: {work}"
        # a pinned backend's refinement finds the clouds its localisations left on its replica
        # (round-robin alone sends every other call to the replica that never saw them)
        descriptor = ZenohDescriptor(session, timeout=120)
        for _ in range(2):
            one = descriptor.pinned()
            found = [
                one.localize(LocalizeRequest(c, cloud, queries[:64], np.zeros((64, 640)), starts=2))
                for c, cloud in (("mug", demo.cloud_A), ("bowl", demo.cloud_B))
            ]
            none = np.zeros((0, 3))
            term = EnergyTerm("mug", none, cloud_id=found[0].cloud_id)
            refined = one.refine(RefineRequest("bowl", none, demo.T_B.matrix[None], [term], 1.0, steps=2, cloud_id=found[1].cloud_id))
            assert refined.poses.shape == (1, 4, 4)
        session.close()
    finally:
        launcher.stop()
