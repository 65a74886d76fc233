"""The solver talks to the descriptor service through this narrow interface. The descriptor's
own core satisfies it in-process (tests, one-process tools); over Zenoh a thin proxy does."""

from __future__ import annotations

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


class ZenohDescriptor:
    def __init__(self, session, timeout: float = 30.0, train_timeout: float = 900.0) -> None:
        self.balancer = Balancer(session, "descriptor")  # spreads solves over descriptor replicas
        self.timeout = timeout
        self.train_timeout = train_timeout  # fitting a task's energy takes minutes on a CPU

    def descriptors(self, req: DescriptorsRequest) -> DescriptorsReply:
        return self.balancer.call("descriptors", req, DescriptorsReply, self.timeout)

    def localize(self, req: LocalizeRequest) -> LocalizeReply:
        return self.balancer.call("localize", req, LocalizeReply, self.timeout)

    def train_energy(self, req: EnergyTrainRequest) -> EnergyTrainReply:
        return self.balancer.call("train_energy", req, EnergyTrainReply, self.train_timeout)

    def refine(self, req: RefineRequest) -> RefineReply:
        return self.balancer.call("refine", req, RefineReply, self.timeout)
