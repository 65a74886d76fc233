"""Key expressions: queryables `rndf/<service>/<verb>` (and the same verb of one instance,
`rndf/<service>/instance/<instance>/<verb>`, for callers that spread load over replicas),
health, liveliness, publications."""

from __future__ import annotations

PREFIX = "rndf"
SERVICES: tuple[str, ...] = ("perception", "descriptor", "solver", "grasp", "planner", "sim")

VERBS: dict[str, tuple[str, ...]] = {
    "perception": ("segment", "locate"),
    "descriptor": ("encode", "descriptors", "localize", "train_energy", "refine"),
    "solver": ("solve", "teach", "tasks", "sequence"),
    "grasp": ("propose",),
    "planner": ("plan", "execute"),
    "sim": ("reset", "capture", "robot_state", "follow", "judge"),
}

PLACE_POSE = f"{PREFIX}/place_pose"
ALIVE_ALL = f"{PREFIX}/alive/**"


def verb(service: str, name: str) -> str:
    if service not in VERBS or name not in VERBS[service] + ("health",):
        raise KeyError(f"no verb {service}/{name}; known: {VERBS.get(service, SERVICES)}")
    return f"{PREFIX}/{service}/{name}"


def instance_verb(service: str, instance: str, name: str) -> str:
    """One replica's own key for `verb(service, name)`: Zenoh hands a query for a key served by
    several complete queryables to one of them (measured: always the same), so spreading load
    over replicas is the caller's choice of instance."""
    return f"{PREFIX}/{service}/instance/{instance}/{verb(service, name).rsplit('/', 1)[1]}"


def health(service: str) -> str:
    return verb(service, "health")


def alive(service: str, instance: str) -> str:
    return f"{PREFIX}/alive/{service}/{instance}"


def parse_alive(key: str) -> tuple[str, str]:
    """`rndf/alive/<service>/<instance>` -> (service, instance)."""
    parts = key.split("/")
    if len(parts) != 4 or parts[:2] != [PREFIX, "alive"]:
        raise ValueError(f"not a liveliness key: {key!r}")
    return parts[2], parts[3]
