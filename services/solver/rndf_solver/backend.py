"""The solver talks to the descriptor service through this narrow interface. The descriptor's
own core satisfies it in-process (tests, one-process tools); over Zenoh a thin proxy does."""

from __future__ import annotations

import copy
from typing import Protocol

from rndf_protocol.messages import (
    DescriptorsReply,
    DescriptorsRequest,
    EnergyTrainReply,
    EnergyTrainRequest,
    LocalizeReply,
    LocalizeRequest,
    RefineReply,
    RefineRequest,
)
from rndf_protocol.transport import Balancer


class DescriptorBackend(Protocol):
    def descriptors(self, req: DescriptorsRequest) -> DescriptorsReply: ...

    def localize(self, req: LocalizeRequest) -> LocalizeReply: ...

    def train_energy(self, req: EnergyTrainRequest) -> EnergyTrainReply: ...

    def refine(self, req: RefineRequest) -> RefineReply: ...

    def pinned(self) -> DescriptorBackend:
        """This backend with every call going to one descriptor, for one solve: a refinement
        names the clouds its localisations left there (`LocalizeReply.cloud_id`)."""
        ...


class ZenohDescriptor:
    def __init__(self, session, timeout: float = 30.0, train_timeout: float = 900.0) -> None:
        self.balancer = Balancer(session, "descriptor")  # spreads solves over descriptor replicas
        self.timeout = timeout
        self.train_timeout = train_timeout  # fitting a task's energy takes minutes on a CPU
        self.instance: str | None = None  # pinned to this replica (None: the next, round-robin)

    def pinned(self) -> ZenohDescriptor:
        one = copy.copy(self)
        one.instance = self.balancer.pick()
        return one

    def descriptors(self, req: DescriptorsRequest) -> DescriptorsReply:
        return self.balancer.call("descriptors", req, DescriptorsReply, self.timeout, self.instance)

    def localize(self, req: LocalizeRequest) -> LocalizeReply:
        return self.balancer.call("localize", req, LocalizeReply, self.timeout, self.instance)

    def train_energy(self, req: EnergyTrainRequest) -> EnergyTrainReply:
        return self.balancer.call("train_energy", req, EnergyTrainReply, self.train_timeout, self.instance)

    def refine(self, req: RefineRequest) -> RefineReply:
        return self.balancer.call("refine", req, RefineReply, self.timeout, self.instance)
