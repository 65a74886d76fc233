"""`rndf train ndf` and `rndf report ndf`."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

CATEGORIES = ("mug", "bowl", "bottle", "rack", "container")


def _train(args: argparse.Namespace) -> int:
    from rndf_descriptor.training import TrainConfig, train
    from rndf_descriptor.weights import WEIGHTS_DIR

    cfg = TrainConfig(
        categories=tuple(args.categories),
        data_dir=Path(args.data),
        run_dir=Path(args.run_dir) / args.name,
        out=Path(args.out) if args.out else WEIGHTS_DIR / f"ndf_{args.name}.safetensors",
        max_steps=args.steps,
        max_minutes=args.minutes,
        batch=args.batch,
        threads=args.threads,
        seed=args.seed,
    )
    train(cfg)
    return 0


def _report(args: argparse.Namespace) -> int:
    from rndf_descriptor.report import report

    figures = report(Path(args.data), Path(args.real_meshes) if args.real_meshes else None, samples=args.samples)
    print(json.dumps(figures, indent=2 if not args.json else None))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    train = sub.add_parser("train", help="train a model (ndf)")
    train.add_argument("model", choices=["ndf"])
    train.add_argument("--categories", "--category", nargs="+", default=list(CATEGORIES), choices=CATEGORIES)
    train.add_argument("--name", default="shared", help="run name; weights go to weights/ndf_<name>.safetensors")
    train.add_argument("--data", default="data/ndf")
    train.add_argument("--run-dir", default="runs/ndf")
    train.add_argument("--out", default=None)
    train.add_argument("--steps", type=int, default=12000)
    train.add_argument("--minutes", type=float, default=120.0)
    train.add_argument("--batch", type=int, default=16)
    train.add_argument("--threads", type=int, default=2)
    train.add_argument("--seed", type=int, default=0)
    train.set_defaults(func=_train)
    rep = sub.add_parser("report", help="recompute a model's quality figures (ndf)")
    rep.add_argument("model", choices=["ndf"])
    rep.add_argument("--data", default="data/ndf")
    rep.add_argument("--real-meshes", default="../shared/real-meshes")
    rep.add_argument("--samples", type=int, default=64)
    rep.add_argument("--json", action="store_true")
    rep.set_defaults(func=_report)
