"""rndf's client side: RelationClient (Python), the `rndf` command and the local launcher."""

from rndf_client.client import AsyncRelationClient, RelationClient

__all__ = ["AsyncRelationClient", "RelationClient"]
