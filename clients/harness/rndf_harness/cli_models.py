"""`rndf train ndf` and `rndf report ndf`."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from rndf_harness.cli_common import add_weights_argument

CATEGORIES = ("mug", "bowl", "bottle", "rack", "container")


def _train(args: argparse.Namespace) -> int:
    from rndf_descriptor.training import TrainConfig, export, train
    from rndf_descriptor.weights import WEIGHTS_DIR

    cfg = TrainConfig(
        categories=tuple(args.categories),
        data_dir=Path(args.data),
        run_dir=Path(args.run_dir) / args.name,
        out=Path(args.out) if args.out else WEIGHTS_DIR / f"ndf_{args.name}.safetensors",
        init=Path(args.init) if args.init else None,
        max_steps=args.steps,
        max_minutes=args.minutes,
        schedule=args.schedule,
        batch=args.batch,
        points=args.points,
        keypoint_queries=args.keypoint_queries,
        threads=args.threads,
        seed=args.seed,
    )
    summary = export(cfg) if args.export_only else train(cfg)
    if args.plot:
        import shutil

        shutil.copyfile(cfg.run_dir / "loss.png", args.plot)
    if args.save:
        from rndf_harness.results import save_record

        save_record(
            args.save,
            f"NDF training ({args.name})",
            {"training": summary},
            "Trained on this 2-core CPU; sdf_l1_mm / iou on 512 test clouds.",
        )
    return 0


def _report(args: argparse.Namespace) -> int:
    from rndf_harness.ndf_report import localize_benchmark, report

    if args.model == "localize":
        if args.weights:
            raise SystemExit("rndf report: --weights is for `ndf`; `localize` benchmarks the shipped models")
        figures = {c: localize_benchmark(c, problems=args.problems) for c in args.categories}
    else:
        figures = report(Path(args.data), Path(args.real_meshes) if args.real_meshes else None, samples=args.samples, weights=args.weights)
    print(json.dumps(figures, indent=None if args.json else 2))
    if args.save:
        from rndf_harness.results import save_record

        title = (
            f"NDF quality (test instances and real meshes{f', NDF weights {args.weights}' if args.weights else ''})"
            if args.model == "ndf"
            else "Pose localisation: default search vs reference settings"
        )
        save_record(args.save, title, figures, NOTES[args.model])
    return 0


NOTES = {
    "ndf": "sdf_l1: mm, queries within 5 mm of the surface; sdf_l1_keypoints: the same within 3 cm of a labelled keypoint (thin parts: pegs, handles); iou: occupancy of the box queries; equivariance_rel_err: relative change of descriptors under a random SE(3) motion of cloud and points; keypoint_transfer_mm: median error of nearest-descriptor transfer of `keypoint` between two test instances in random poses (rack: nearest peg tip). real.*: the scanned meshes in assets/real-meshes, rendered like training clouds; real transfer is procedural rim/cap point -> the real mesh's top centre.",
    "localize": "Query points (500) around the keypoint of one upright test instance; the other test instance in a uniformly random pose; success: the found pose carries the keypoint within 20 mm of its truth. Timings on this 2-core CPU, single process.",
}


def register(sub: argparse._SubParsersAction) -> None:
    train = sub.add_parser("train", help="train a model (ndf)")
    train.add_argument("model", choices=["ndf"])
    train.add_argument("--categories", "--category", nargs="+", default=list(CATEGORIES), choices=CATEGORIES)
    train.add_argument("--name", default="shared", help="run name; weights go to weights/ndf_<name>.safetensors")
    train.add_argument("--data", default="data/ndf")
    train.add_argument("--run-dir", default="runs/ndf")
    train.add_argument("--out", default=None)
    train.add_argument("--init", default=None, help="start from these weights (fine-tune), e.g. the shared model's")
    train.add_argument("--steps", type=int, default=12000)
    train.add_argument("--minutes", type=float, default=120.0)
    train.add_argument(
        "--schedule", choices=["steps", "minutes"], default="steps", help="the learning-rate decay runs over --steps or over --minutes"
    )
    train.add_argument("--batch", type=int, default=16)
    train.add_argument("--points", type=int, default=256, help="cloud size after density normalisation (thin parts need more)")
    train.add_argument(
        "--keypoint-queries", type=float, default=0.0, help="fraction of near-surface queries taken at labelled keypoints (thin parts)"
    )
    train.add_argument("--threads", type=int, default=2)
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--export-only", action="store_true", help="no training: figures, plot and weights from the last checkpoint")
    train.add_argument("--plot", default=None, help="copy the loss curves PNG here, e.g. docs/results/ndf_training.png")
    train.add_argument("--save", default=None, help="save the training summary for `rndf results`")
    train.set_defaults(func=_train)
    rep = sub.add_parser("report", help="recompute a model's quality figures (ndf)")
    rep.add_argument("model", choices=["ndf", "localize"])
    rep.add_argument("--categories", nargs="+", default=["mug", "rack"], choices=CATEGORIES, help="for localize")
    rep.add_argument("--problems", type=int, default=6, help="for localize")
    rep.add_argument("--data", default="data/ndf")
    rep.add_argument("--real-meshes", default="assets/real-meshes")
    add_weights_argument(rep, when="for ndf: ")
    rep.add_argument("--samples", type=int, default=64)
    rep.add_argument("--json", action="store_true")
    rep.add_argument("--save", default=None, help="also save a record for `rndf results`, e.g. docs/results/ndf.json")
    rep.set_defaults(func=_report)
