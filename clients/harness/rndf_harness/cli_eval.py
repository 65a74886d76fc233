"""`rndf dataset` (NDF training data) and `rndf objects` (the contact sheet)."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from rndf_harness.cli_common import add_weights_argument


def _emit(figures: dict, save: str | None, title: str, notes: str) -> None:
    """Print the figures; with --save, also keep them as a record for `rndf results`."""
    print(json.dumps(figures))
    if save:
        from rndf_harness.results import save_record

        save_record(save, title, figures, notes)


def _dataset(args: argparse.Namespace) -> int:
    from rndf_harness.dataset import DatasetSpec, generate

    spec = DatasetSpec(
        category=args.category,
        samples=args.samples,
        out_dir=Path(args.out),
        mesh_dir=Path(args.meshes) if args.meshes else None,
        procedural=not args.meshes_only,
        split=args.split,
        seed=args.seed,
        family=args.family,
    )
    start = time.time()
    generate(spec, workers=args.workers)
    minutes = (time.time() - start) / 60
    figures = {
        "category": args.category,
        "samples": args.samples,
        "minutes": round(minutes, 2),
        "samples_per_minute": round(args.samples / max(minutes, 1e-9)),
        "workers": args.workers,
    }
    _emit(figures, args.save, f"NDF dataset generation ({args.category})", "Fresh shards only (finished shards are skipped); 2-core CPU.")
    return 0


def _contact_sheet(args: argparse.Namespace) -> int:
    from rndf_harness.contact_sheet import contact_sheet

    print(contact_sheet(Path(args.out), per_category=args.per_category))
    return 0


def _demos(args: argparse.Namespace) -> int:
    from rndf_harness.demos import make_demos

    paths = make_demos(args.task, args.count, Path(args.out) / args.task, seed=args.seed)
    print(json.dumps({"task": args.task, "demos": len(paths), "out": str(paths[0].parent)}))
    return 0


def _in_process_solver(args: argparse.Namespace):
    """Solver and descriptor cores in this process, with the requested method or ablation."""
    from rndf_protocol.demos import load_demos
    from rndf_solver.core import SHIPPED_DEMOS

    if args.method == "patch_match":
        from rndf_harness.baselines import PatchMatch

        return PatchMatch(load_demos(SHIPPED_DEMOS / args.task)[2]).solve
    from rndf_descriptor.core import DescriptorCore

    if args.method == "pose_regression":
        from rndf_harness.baselines import PoseRegression

        _, categories, demos = load_demos(SHIPPED_DEMOS / args.task)
        return PoseRegression(demos, categories, DescriptorCore(args.weights)).solve
    from rndf_solver.core import SolverCore
    from rndf_solver.relational import SolveConfig, TeachConfig

    task_dir = Path(args.task_dir).expanduser()
    descriptor = DescriptorCore(args.weights)
    if args.keypoint_noise > 0 or args.ablation in ("single_demo", "no_alignment"):  # taught afresh from the shipped demos
        import tempfile

        from rndf_harness.evaluate import with_keypoint_noise
        from rndf_solver.core import SHIPPED_TASKS
        from rndf_solver.relational import teach
        from rndf_solver.taskfile import TaskRegistry, save_task

        task_dir = Path(tempfile.mkdtemp(prefix=f"rndf-{args.ablation or 'keypoint-noise'}-"))
        name, categories, demos = load_demos(SHIPPED_DEMOS / args.task)
        if args.ablation == "single_demo":
            demos = [d for d in demos if d.keypoint is not None][:1]
        if args.keypoint_noise > 0:
            demos = with_keypoint_noise(demos, args.keypoint_noise, args.seed)
        # the pair energy is fitted on the demos' poses alone, not on x_AB: with only the keypoint
        # moved, the shipped one serves; otherwise it is fitted as long as the shipped one was
        shipped = TaskRegistry([SHIPPED_TASKS]).get(name)
        steps = int(shipped.energy_figures.get("train_steps", 0))
        cfg = TeachConfig(align=args.ablation != "no_alignment", energy=args.keypoint_noise == 0, energy_steps=steps)
        task = teach(name, categories, demos, descriptor, cfg)
        if args.keypoint_noise > 0:
            task.energy, task.energy_hidden, task.energy_figures = shipped.energy, shipped.energy_hidden, shipped.energy_figures
        save_task(task, task_dir)
    return SolverCore(descriptor, task_dir, solve_cfg=SolveConfig(refine=args.ablation != "no_ebm")).solve


def _eval(args: argparse.Namespace) -> int:
    if args.all:
        return _eval_all(args)
    if not args.task:
        raise SystemExit("rndf eval: --task is required (or --all)")
    _save_eval(args, _run_eval(args))
    return 0


def _object_sources(args: argparse.Namespace) -> dict[str, str | Path] | None:
    """--objects CATEGORY=DIR|FAMILY ...: per category, a folder of the user's meshes or the name
    of a procedural family (e.g. rack=paper:hard) to take instead of the category's own."""
    if not args.objects:
        return None
    from rndf_sim.objects import CATEGORIES, families

    out: dict[str, str | Path] = {}
    for item in args.objects:
        category, _, source = item.partition("=")
        if category not in CATEGORIES or not source:
            raise SystemExit(
                f"rndf {args.command}: --objects takes CATEGORY=DIR|FAMILY with CATEGORY one of {', '.join(CATEGORIES)}, got {item!r}"
            )
        if source in families(category):
            out[category] = source
        elif Path(source).is_dir():
            out[category] = Path(source).resolve()
        else:
            raise SystemExit(
                f"rndf {args.command}: --objects {item}: no folder {source!r}, and {category}'s families are {', '.join(families(category))}"
            )
    return out


def _eval_objects(args: argparse.Namespace) -> dict | None:
    """The eval's objects: a family by name, a folder's meshes loaded and repaired here."""
    from rndf_sim.objects import load_mesh_directory

    sources = _object_sources(args)
    return None if sources is None else {c: s if isinstance(s, str) else load_mesh_directory(s, c) for c, s in sources.items()}


def _record_dir(args: argparse.Namespace) -> Path | None:
    return Path(args.record_dir) if args.record_dir else None


def _run_eval(args: argparse.Namespace) -> dict:
    from rndf_harness.evaluate import run_trials

    if not args.in_process and (args.method != "rndf" or args.ablation or args.keypoint_noise or args.weights):
        raise SystemExit(
            "rndf eval: --method, --ablation, --keypoint-noise and --weights need --in-process (the running stack serves R-NDF as taught)"
        )
    if args.method == "patch_match" and args.weights:
        raise SystemExit("rndf eval: --method patch_match uses no NDF, so --weights would change nothing")
    if args.keypoint_noise < 0 or (args.keypoint_noise and (args.method != "rndf" or args.ablation)):
        raise SystemExit("rndf eval: --keypoint-noise is a fraction >= 0 of A's size, for R-NDF without another ablation")
    if args.in_process:  # development: solver + descriptor cores in this process, no stack
        result = run_trials(
            args.task,
            args.setting,
            args.trials,
            args.seed,
            _in_process_solver(args),
            args.cameras,
            _eval_objects(args),
            _record_dir(args),
        )
    else:
        from rndf_protocol import keys
        from rndf_protocol.messages import SolveReply
        from rndf_protocol.transport import call, open_session

        session = open_session()
        try:
            result = run_trials(
                args.task,
                args.setting,
                args.trials,
                args.seed,
                lambda req: call(session, keys.verb("solver", "solve"), req, SolveReply, 120.0),
                args.cameras,
                _eval_objects(args),
                _record_dir(args),
            )
        finally:
            session.close()
    result.update(
        method=args.method,
        ablation=args.ablation or "none",
        cameras=args.cameras,
        objects=" ".join(args.objects) or "procedural",
        keypoint_noise=args.keypoint_noise,
    )
    return result


def _save_eval(args: argparse.Namespace, result: dict) -> None:
    from collections import Counter

    summary = {k: v for k, v in result.items() if k != "outcomes"}
    summary["reasons"] = dict(Counter(o["reason"] for o in result["outcomes"]))
    print(json.dumps(result if args.json else summary), flush=True)
    if args.save:
        from rndf_harness.results import save_record

        qualifiers = [
            args.setting,
            args.method,
            args.ablation,
            f"{args.cameras} cameras",
            f"keypoint noise {args.keypoint_noise:g} of A's size" if args.keypoint_noise else "",
            f"NDF weights {args.weights}" if args.weights else "",  # not the shipped models
        ]
        save_record(
            args.save,
            f"Success: {args.task} ({', '.join(q for q in qualifiers if q)})",
            summary,
            "Unseen (test-split) instances; judged by contact after 2 s, upright within 15 deg (bowl, bottle), no deep contact, flip test for resting relations. placement error: B's relation point to A's before physics.",
        )


KEYPOINT_NOISE = (0.05, 0.1, 0.2)  # the noise curve's points besides 0 (the first cell)

# `rndf eval --all`: every cell of the report, most telling first; each cell's record is kept, so a
# rerun resumes where an interrupted one stopped (--force recomputes).
# (setting, method, ablation, cameras, keypoint noise as a fraction of A's size)
ALL_CELLS = (
    [("upright", "rndf", "", 4, 0.0)]
    + [("upright", "rndf", "no_ebm", 4, 0.0), ("upright", "patch_match", "", 4, 0.0), ("arbitrary", "rndf", "", 4, 0.0)]
    + [("upright", "pose_regression", "", 4, 0.0), ("arbitrary", "patch_match", "", 4, 0.0), ("arbitrary", "pose_regression", "", 4, 0.0)]
    + [("upright", "rndf", "", 1, 0.0), ("upright", "rndf", "single_demo", 4, 0.0), ("upright", "rndf", "no_alignment", 4, 0.0)]
    + [("upright", "rndf", "", 4, noise) for noise in KEYPOINT_NOISE]
)


def _eval_all(args: argparse.Namespace) -> int:
    import copy

    from rndf_harness.results import write_results
    from rndf_sim.task_table import RELATIONS

    out = Path(args.results_dir)
    for setting, method, ablation, cameras, noise in ALL_CELLS:
        for task in RELATIONS:
            name = (
                f"success_{task}_{setting}_{method}"
                + (f"_{ablation}" if ablation else "")
                + ("" if cameras == 4 else f"_{cameras}cam")
                + (f"_noise{round(100 * noise):02d}" if noise else "")
            )
            path = out / f"{name}.json"
            if path.exists() and not args.force:
                continue
            cell = copy.copy(args)
            cell.task, cell.setting, cell.method, cell.ablation, cell.cameras, cell.keypoint_noise = (
                task,
                setting,
                method,
                ablation,
                cameras,
                noise,
            )
            cell.in_process, cell.save, cell.json, cell.objects = True, str(path), False, []
            # the report's recordings: a few successes and failures of the main cells
            cell.record_dir = str(out / "recordings") if (method, ablation, cameras, noise) == ("rndf", "", 4, 0.0) else ""
            for stale in (out / "recordings").glob(f"{task}_{setting}_trial*.rrd") if cell.record_dir else []:
                stale.unlink()  # this cell's recordings are made afresh
            _save_eval(cell, _run_eval(cell))
    print(write_results(out, Path(args.results_out)))
    return 0


def _grasp_eval(args: argparse.Namespace) -> int:
    from rndf_harness.grasp_eval import grasp_trials

    figures = grasp_trials(args.categories, args.trials, args.seed)
    _emit(
        figures,
        args.save,
        "Grasp success in simulation",
        "Unseen instances upright; antipodal grasp on the rendered cloud, planned pick (pre-grasp, straight approach, close, lift 15 cm); success: the object rises with the hand.",
    )
    return 0


def _perception_eval(args: argparse.Namespace) -> int:
    from rndf_harness.perception_eval import perception_trials

    figures = perception_trials(args.trials, args.seed)
    _emit(
        figures,
        args.save,
        "Perception against ground-truth masks",
        "Points of the returned A/B clouds within 6 mm (+3x noise) of the masked truth (precision) and truth points within that of the returned cloud (recall); table-plane margin excluded; unseen instances of the three tasks' pairs.",
    )
    return 0


def _bench(args: argparse.Namespace) -> int:
    from rndf_harness.bench import bench

    figures = bench(args.task, args.trials, args.seed, args.task_dir, args.device)
    if args.throughput:  # end to end through RelationClient over Zenoh, 1 and 2 descriptor replicas
        from rndf_harness.soak import throughput
        from rndf_protocol.demos import load_demos
        from rndf_solver.core import SHIPPED_DEMOS

        demo = load_demos(SHIPPED_DEMOS / args.task)[2][0]
        figures["throughput"] = throughput(args.task, {"A": demo.cloud_A, "B": demo.cloud_B}, solves=args.throughput_solves)
    _emit(
        figures,
        args.save,
        f"Solve latency: default vs reference search ({args.task})",
        "Same trials for both; p50/p95 of the solve (both stages) in-process on this 2-core CPU; target: default p50 <= 0.5 s, >= 100x faster than reference, success no lower.",
    )
    return 0


def _demo(args: argparse.Namespace) -> int:
    from rndf_harness.demo import demo
    from rndf_sim.objects import mesh_files

    sources = _object_sources(args)
    # the sim service loads a user's mesh itself: it is sent the file's path
    objects = None if sources is None else {c: s if isinstance(s, str) else mesh_files(s) for c, s in sources.items()}
    return demo(args.task, args.seed, args.json, args.connect, args.episodes, args.record_dir or None, args.save, objects)


def register(sub: argparse._SubParsersAction) -> None:
    from rndf_sim.objects import CATEGORIES, SPLITS

    ds = sub.add_parser("dataset", help="render NDF training data (clouds + SDF samples) into shards")
    ds.add_argument("--category", required=True, choices=CATEGORIES)
    ds.add_argument("--samples", type=int, required=True)
    ds.add_argument("--split", default="train", choices=list(SPLITS))
    ds.add_argument("--out", default="data/ndf")
    ds.add_argument("--meshes", default=None, help="a directory of your own meshes of this category")
    ds.add_argument("--meshes-only", action="store_true", help="use only --meshes, no procedural instances")
    ds.add_argument("--workers", type=int, default=2)
    ds.add_argument("--seed", type=int, default=0)
    ds.add_argument(
        "--family",
        default="ours",
        help="procedural family: ours (default), e.g. rack's paper:easy|paper:medium|paper:hard|real, or wide (all mixed)",
    )
    ds.add_argument("--save", default=None, help="save the rate for `rndf results`")
    ds.set_defaults(func=_dataset)
    ob = sub.add_parser("objects", help="draw the contact sheet of procedural instances")
    ob.add_argument("--out", default="docs/objects.png")
    ob.add_argument("--per-category", type=int, default=8)
    ob.set_defaults(func=_contact_sheet)
    from rndf_sim.task_table import RELATIONS as TASKS

    dm = sub.add_parser("demos", help="record demonstrations of a task in the simulated world")
    dm.add_argument("--task", required=True, choices=list(TASKS))
    dm.add_argument("--count", type=int, default=10)
    dm.add_argument("--out", default="demos")
    dm.add_argument("--seed", type=int, default=0)
    dm.set_defaults(func=_demos)
    ev = sub.add_parser("eval", help="success over simulated trials on unseen instances")
    ev.add_argument("--task", default=None, choices=list(TASKS))
    ev.add_argument("--setting", default="upright", choices=["upright", "arbitrary"])
    ev.add_argument("--trials", type=int, default=10)
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument("--cameras", type=int, default=4)
    ev.add_argument("--json", action="store_true", help="print every trial's outcome")
    ev.add_argument("--save", default=None, help="save the summary for `rndf results`")
    ev.add_argument("--in-process", action="store_true", help="run solver and descriptor here (development)")
    ev.add_argument("--task-dir", default="~/.local/share/rndf/tasks", help="with --in-process: taught tasks")
    ev.add_argument(
        "--method", default="rndf", choices=["rndf", "patch_match", "pose_regression"], help="with --in-process: R-NDF or a baseline"
    )
    add_weights_argument(ev, when="with --in-process: ")
    ev.add_argument("--ablation", default="", choices=["", "no_ebm", "single_demo", "no_alignment"], help="with --in-process")
    ev.add_argument("--keypoint-noise", type=float, default=0.0, help="with --in-process: move x_AB this fraction of A's size")
    ev.add_argument(
        "--objects",
        nargs="+",
        default=[],
        help="CATEGORY=DIR: your meshes of a category instead of procedural ones; CATEGORY=FAMILY: test instances of a procedural family, e.g. rack=paper:easy|paper:medium|paper:hard|real",
    )
    ev.add_argument("--record-dir", default="", help="Rerun recordings of the first success and the first failure here")
    ev.add_argument("--all", action="store_true", help="every cell of the report (resumable), then success.png and RESULTS.md")
    ev.add_argument("--force", action="store_true", help="with --all: recompute cells that already have a record")
    ev.add_argument("--results-dir", default="docs/results")
    ev.add_argument("--results-out", default="docs/RESULTS.md")
    ev.set_defaults(func=_eval)
    ge = sub.add_parser("eval-grasp", help="grasp success in simulation (grasp + planner cores in-process)")
    ge.add_argument("--categories", nargs="+", default=["mug", "bowl", "bottle"])
    ge.add_argument("--trials", type=int, default=10, help="per category")
    ge.add_argument("--seed", type=int, default=0)
    ge.add_argument("--save", default=None)
    ge.set_defaults(func=_grasp_eval)
    pe = sub.add_parser("eval-perception", help="perception precision/recall against ground-truth masks")
    pe.add_argument("--trials", type=int, default=9)
    pe.add_argument("--seed", type=int, default=0)
    pe.add_argument("--save", default=None)
    pe.set_defaults(func=_perception_eval)
    be = sub.add_parser("bench", help="solve latency and success: default vs reference search settings")
    be.add_argument("--task", default="bowl_on_mug", choices=list(TASKS))
    be.add_argument("--trials", type=int, default=5)
    be.add_argument("--seed", type=int, default=0)
    be.add_argument("--device", default="cpu", choices=["cpu", "cuda", "auto"])
    be.add_argument("--task-dir", default="", help="taught tasks (default: the shipped ones)")
    be.add_argument("--throughput", action="store_true", help="also solves/s over Zenoh: 1, 4, 8 clients x 1, 2 descriptor replicas")
    be.add_argument("--throughput-solves", type=int, default=2, help="solves per client in each throughput cell")
    be.add_argument("--json", action="store_true", help="(the output is always JSON)")
    be.add_argument("--save", default=None)
    be.set_defaults(func=_bench)
    de = sub.add_parser("demo", help="one simulated pick-and-place episode through the services")
    de.add_argument(
        "--task", default="bottle_in_container", choices=list(TASKS), help="default: the task that runs end to end most reliably today"
    )
    de.add_argument("--seed", type=int, default=0)
    de.add_argument("--connect", default=None, help="use the stack behind this router endpoint")
    de.add_argument("--json", action="store_true")
    de.add_argument("--record-dir", default="runs/demo", help="where each episode's Rerun .rrd goes ('' for none)")
    de.add_argument("--episodes", type=int, default=1, help="several episodes (seeds seed, seed+1, ...): per-stage success")
    de.add_argument("--save", default=None, help="with --episodes: save the summary for `rndf results`")
    de.add_argument(
        "--objects",
        nargs="+",
        default=[],
        help="CATEGORY=DIR: your meshes of a category (e.g. mug=assets/real-meshes/mug); CATEGORY=FAMILY: a procedural family, e.g. rack=paper:hard",
    )
    de.set_defaults(func=_demo)
