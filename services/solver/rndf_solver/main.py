"""rndf-solver: R-NDF solve / teach / tasks over Zenoh; every solve is published on rndf/place_pose."""

from __future__ import annotations

from pathlib import Path

from rndf_protocol import encode, keys
from rndf_protocol.config import load_service_config
from rndf_protocol.messages import PlacePose, SequenceRequest, SolveRequest, TasksRequest, TeachRequest
from rndf_protocol.transport import ServiceRuntime
from rndf_solver import __version__
from rndf_solver.backend import ZenohDescriptor
from rndf_solver.config import SolverConfig
from rndf_solver.core import SolverCore
from rndf_solver.relational import SolveConfig


def main(argv: list[str] | None = None) -> None:
    cfg = load_service_config(SolverConfig, "solver", Path(__file__).with_name("config.toml"), argv)
    runtime = ServiceRuntime("solver", __version__, workers=cfg.workers)
    publisher = runtime.session.declare_publisher(keys.PLACE_POSE)
    last: list[bytes] = []

    def publish(msg: PlacePose) -> None:
        data = encode(msg)
        last[:] = [data]
        publisher.put(data)

    def latest(query) -> None:  # late joiners ask for the last pose
        if last:
            query.reply(keys.PLACE_POSE, last[0])
        query.drop()

    runtime.declare_queryable(keys.PLACE_POSE, latest)

    core = SolverCore(
        ZenohDescriptor(runtime.session, cfg.descriptor_timeout_s),
        Path(cfg.task_dir),
        publish,
        SolveConfig(seat_hangs=cfg.seat_hangs, stand_rests=cfg.stand_rests),
    )
    runtime.serve("solve", SolveRequest, core.solve)
    runtime.serve("teach", TeachRequest, core.teach)
    runtime.serve("tasks", TasksRequest, core.tasks)
    runtime.serve("sequence", SequenceRequest, core.sequence)
    runtime.run_forever()


if __name__ == "__main__":
    main()
