"""The solver talks to the descriptor service through this narrow interface. The descriptor's
own core satisfies it in-process (tests, one-process tools); over Zenoh a thin proxy does."""

from __future__ import annotations

from typing import Protocol

from rndf_protocol import keys
from rndf_protocol.messages import DescriptorsReply, DescriptorsRequest, LocalizeReply, LocalizeRequest
from rndf_protocol.transport import call


class DescriptorBackend(Protocol):
    def descriptors(self, req: DescriptorsRequest) -> DescriptorsReply: ...

    def localize(self, req: LocalizeRequest) -> LocalizeReply: ...


class ZenohDescriptor:
    def __init__(self, session, timeout: float = 30.0) -> None:
        self.session = session
        self.timeout = timeout

    def descriptors(self, req: DescriptorsRequest) -> DescriptorsReply:
        return call(self.session, keys.verb("descriptor", "descriptors"), req, DescriptorsReply, self.timeout)

    def localize(self, req: LocalizeRequest) -> LocalizeReply:
        return call(self.session, keys.verb("descriptor", "localize"), req, LocalizeReply, self.timeout)
