"""`aquawam eval`: run a policy on the benchmark's trials in parallel, judge, tabulate, resume.

Each trial is run in a worker process; the parent appends its record and trajectory to the run
folder atomically, so an interrupted run resumes where it stopped and a stricter judge re-scores
the saved trajectories without re-running anything (``--judge strict-0.5``).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
from dataclasses import asdict
from pathlib import Path

import numpy as np

from aquawam_edge.atomic import atomic_write, atomic_write_text
from aquawam_edge.cli_args import positive_int, unmakeable_folder, unwritable_file
from sim.tasks.judges import JUDGES, get_judge, grasp_attempts
from sim.tasks.metrics import format_table, summary
from sim.tasks.records import RecordStore, TrialRecord, make_record, trajectory_name
from sim.tasks.registry import FAMILIES, SUBFAMILIES, TASKS, UnknownTaskError, get_task, select_tasks
from sim.tasks.worlds import PERTURBATIONS, PerturbationError, trial_spec

EPISODE_DIR = "episodes"
#: What a run folder's trials were flown with beyond their records: the learned policies' bundle.
RUN_FILE = "run.json"


def plan_trials(tasks: str | list[str], trials: int | None, perturbation: str = "none") -> tuple[list[tuple[str, int]], list[str]]:
    """(task, trial) pairs to run (the paper's counts unless ``trials``), and tasks skipped
    because the perturbation does not apply to them."""
    out, skipped = [], []
    for t in select_tasks(tasks):
        try:
            trial_spec(t.name, 0, perturbation)
        except PerturbationError:
            skipped.append(t.name)
            continue
        out += [(t.name, k) for k in range(t.trials if trials is None else trials)]
    return out, skipped


def run_one(policy: str, task: str, trial: int, perturbation: str, dvl_dropout: bool):
    """Run and officially judge one trial (in a worker): (record, trajectory, commands, states)."""
    from sim.policies import make_policy
    from sim.rollout import run_trial

    if policy.startswith("aquawam"):
        import benchmarks.runtime_policy  # noqa: F401  (registers the learned policies)

    spec = trial_spec(task, trial, perturbation, dvl_dropout)
    ep = run_trial(make_policy(policy), spec)
    verdict = get_judge("official")(spec, ep.trajectory)
    return make_record(spec, ep.trajectory, verdict, policy), ep.trajectory, ep.commands, ep.states


class RunFolderMismatchError(ValueError):
    """A run folder whose records are another policy's, perturbation's, DVL protocol's or bundle's."""


def _check_bundle(folder: Path, policy: str, has_records: bool) -> None:
    """A learned policy's run folder records its bundle's identity (export.collect.bundle_identity:
    the manifest less provenance) and is resumed only with the same bundle: trials of two bundles
    in one table would be no one's. A folder from before this record (2026-12-24) is taken as it
    is, and records the bundle from then on."""
    if not policy.startswith("aquawam"):
        return
    from benchmarks.runtime_policy import policy_bundle
    from export.collect import bundle_identity

    bundle = policy_bundle(policy)
    if bundle is None:
        return

    try:
        identity = bundle_identity(bundle)
    except (OSError, ValueError) as exc:
        raise RunFolderMismatchError(f"{folder}: the bundle of {policy!r} cannot be read: {exc}") from None
    path = folder / RUN_FILE
    if path.exists():
        try:
            was = json.loads(path.read_text(encoding="utf-8")).get("bundle_identity")
        except (OSError, ValueError, AttributeError) as exc:
            raise RunFolderMismatchError(f"{path} cannot be read ({exc}); give another --out") from None
        if was != identity:
            raise RunFolderMismatchError(
                f"{folder} holds trials flown with another bundle (identity {str(was)[:12]}…, this run's "
                f"{bundle}: {identity[:12]}…); give another --out")
        return
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps({"policy": policy, "bundle": bundle, "bundle_identity": identity,
                                        "recorded_from": "a folder with trials" if has_records else "the start"},
                                       indent=1) + "\n")


def _run_one_star(args):
    """A worker's trial; an exception becomes ("error", job, message), so one trial that cannot be
    run (a diverged simulation, a policy's error) does not end the others."""
    try:
        return run_one(*args)
    except Exception as exc:  # noqa: BLE001 — reported per trial by evaluate, not recorded
        return ("error", args, f"{type(exc).__name__}: {exc}")


def _save_episode(folder: Path, record: TrialRecord, commands: np.ndarray, states: np.ndarray) -> None:
    d = folder / EPISODE_DIR
    d.mkdir(exist_ok=True)
    atomic_write(d / record.trajectory, lambda f: np.savez_compressed(f, commands=commands, states=states))


def evaluate(policy: str, plan: list[tuple[str, int]], folder: Path, perturbation: str = "none",
             dvl_dropout: bool = False, workers: int = 1, progress: bool = True) -> RecordStore:
    """Run every trial of ``plan`` not yet in ``folder``; returns the store. A folder that holds
    trials of another policy, perturbation, DVL protocol or bundle is refused (its trials are not
    these). A trial that raises is not recorded (a resume runs it again); ``store.errors`` lists
    them as ((task, trial), message)."""
    store = RecordStore(folder)
    records = store.load()
    want = (policy, perturbation, bool(dvl_dropout))
    other = sorted({(r.policy, r.perturbation, r.dvl_dropout) for r in records} - {want})
    if other:
        raise RunFolderMismatchError(
            f"{folder} holds trials of policy {other[0][0]!r}, perturbation {other[0][1]!r}, dvl_dropout "
            f"{other[0][2]} (this run: {policy!r}, {perturbation!r}, {bool(dvl_dropout)}); give another --out")
    _check_bundle(folder, policy, bool(records))
    todo = store.remaining(plan)
    jobs = [(policy, task, trial, perturbation, dvl_dropout) for task, trial in todo]
    bar = _bar(len(plan), len(plan) - len(todo), progress, f"eval {policy}")
    if workers > 1 and len(jobs) > 1:
        with mp.get_context("spawn").Pool(workers) as pool:
            for result in pool.imap_unordered(_run_one_star, jobs):
                _store(store, folder, result, bar)
    else:
        for job in jobs:
            _store(store, folder, _run_one_star(job), bar)
    if bar is not None:
        bar.close()
    return store


def _store(store: RecordStore, folder: Path, result, bar) -> None:
    if result[0] == "error":
        _, job, message = result
        store.errors.append(((job[1], job[2]), message))
        if bar is not None:
            bar.update(1)
        return
    record, traj, commands, states = result
    _save_episode(folder, record, commands, states)
    store.append(record, traj)
    if bar is not None:
        bar.update(1)
        bar.set_postfix_str(f"{record.task} #{record.trial}: {'ok' if record.success else 'fail'}")


def _bar(total: int, done: int, progress: bool, desc: str):
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=done, desc=desc, unit="trial")


def records_for(store: RecordStore, plan: list[tuple[str, int]], judge: str) -> list[TrialRecord]:
    """The plan's records, judged from their saved trajectories by ``judge`` as the code has it now
    (the official judge too: a run folder's records keep the verdicts of the judges they were run
    with, and a judge that was corrected since, as the grasp's hold on 2026-12-24, re-scores them)."""
    keys = set(plan)
    return [r for r in store.rescore(judge) if r.key in keys]


def grasp_breakdown(store: RecordStore, records: list[TrialRecord]) -> dict[str, int]:
    """Why grasp trials failed, from each trial's first closing (judges.grasp_attempts): never
    closed, closed outside the window, closed inside it but not held; and the successes."""
    out = {"success": 0, "never_closed": 0, "outside_window": 0, "not_held": 0}
    for r in records:
        if r.family != "grasping":
            continue
        if r.success:
            out["success"] += 1
            continue
        first = next(iter(grasp_attempts(store.trajectory(r))), None)
        out["never_closed" if first is None else "outside_window" if not first["in_window"] else "not_held"] += 1
    return out


def trace_plot(store: RecordStore, record: TrialRecord, path: Path) -> Path:
    """Top view of the path, speed and commands of one recorded trial (like the paper's Figure 4)."""
    spec = trial_spec(record.task, record.trial, record.perturbation, record.dvl_dropout)
    ep_file = store.folder / EPISODE_DIR / record.trajectory
    commands = np.load(ep_file)["commands"] if ep_file.exists() else None
    title = f"{record.task} #{record.trial}: {'success' if record.success else 'failure'}"
    return plot_trace(spec, store.trajectory(record), commands, path, title)


def plot_trace(spec, traj, commands: np.ndarray | None, path: Path, title: str) -> Path:
    """The trace figure: path (top view) with sub-goals and DVL loss, speed, thruster commands."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(15, 4.5))
    p = traj.position_ned_m
    ax[0].plot(p[:, 1], p[:, 0], lw=1.5, label="path")
    goals = np.array([g.position_ned_m for g in spec.subgoals if g.position_ned_m is not None])
    if len(goals):
        ax[0].plot(goals[:, 1], goals[:, 0], "r*", ms=10, label="sub-goals")
    ax[0].plot(p[0, 1], p[0, 0], "go", label="start")
    for t, name in traj.events:
        if name == "dvl_lost":
            k = min(int(np.searchsorted(traj.t_s, t)), len(p) - 1)
            ax[0].plot(p[k, 1], p[k, 0], "kx", ms=10, label="DVL lost")
    ax[0].set(xlabel="east (m)", ylabel="north (m)", title=title, aspect="equal")
    ax[0].legend(fontsize=8)
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(traj.t_s)
    ax[1].plot(traj.t_s[1:], speed)
    ax[1].set(xlabel="t (s)", ylabel="speed over ground (m/s)", title="speed")
    if commands is not None and len(commands):
        ax[2].plot(np.arange(len(commands)) * 0.1, commands[:, :8], lw=0.7)
        ax[2].set(xlabel="t (s)", ylabel="thruster output", title="thruster commands")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def task_selection(text: str) -> tuple[str, ...]:
    """``--tasks``: ``all``, families, sub-families or task names separated by ','; an unknown one
    stops at the parser with what it may be."""
    parts = tuple(s.strip() for s in text.split(",") if s.strip())
    for s in parts or (text,):
        try:
            select_tasks(s)
        except UnknownTaskError:
            raise argparse.ArgumentTypeError(
                f"no task, family or sub-family {s!r}; give all, a family ({', '.join(FAMILIES)}), a sub-family "
                f"({', '.join(SUBFAMILIES)}) or task names ({', '.join(sorted(TASKS))}), separated by ','") from None
    return parts


def plot_trial(text: str) -> tuple[str, int]:
    """``--plot TASK:TRIAL`` → (task, trial), checked before any trial runs."""
    task, sep, trial = text.rpartition(":")
    if not sep or not trial.isdigit():
        raise argparse.ArgumentTypeError(f"expected TASK:TRIAL (a task name, a trial number ≥ 0), got {text!r}")
    try:
        get_task(task)
    except UnknownTaskError as exc:
        raise argparse.ArgumentTypeError(exc.args[0]) from None
    return task, int(trial)


def check_policy(name: str) -> None:
    """Refuse a policy that is not registered (the learned ones included), before any folder exists."""
    from sim.policies import REGISTRY

    if name not in REGISTRY:
        import benchmarks.runtime_policy  # noqa: F401  (registers the learned policies, to check and list them)
    if name not in REGISTRY:
        raise SystemExit(f"aquawam eval: --policy {name!r} is not registered; known: {', '.join(sorted(REGISTRY))}")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--policy", default="expert", help="registered policy (expert, law, aquawam, ...)")
    p.add_argument("--tasks", type=task_selection, default="all",
                   help="all, a family, a sub-family, or task names separated by ','")
    p.add_argument("--trials", type=positive_int, default=None,
                   help="trials per task (default: the paper's counts, 700 in all)")
    p.add_argument("--perturb", default="none", choices=sorted(PERTURBATIONS), help="USIM-Hard perturbation (App. F)")
    p.add_argument("--dvl-dropout", action="store_true", help="the DVL dropout protocol (lock lost for good)")
    p.add_argument("--judge", default="official", choices=sorted(JUDGES), help="judge for the table (re-scores)")
    p.add_argument("--workers", type=positive_int, default=max(1, (os.cpu_count() or 1)), help="parallel processes")
    p.add_argument("--out", type=Path, default=None, help="run folder (default runs/eval/POLICY-PERTURB[-dvl])")
    p.add_argument("--json", type=Path, default=None, help="write {summary, trials} here")
    p.add_argument("--plot", type=plot_trial, action="append", default=[], metavar="TASK:TRIAL",
                   help="save a trace plot of a trial")
    p.add_argument("--no-progress", action="store_true")


def run(args: argparse.Namespace) -> int:
    check_policy(args.policy)  # bad input stops here: no run folder is made, no trial is run
    if args.json is not None and unwritable_file(args.json):
        raise SystemExit(f"aquawam eval: --json {args.json}: not a file path that can be written")
    if args.out is not None and unmakeable_folder(args.out):
        raise SystemExit(f"aquawam eval: --out {args.out}: not a folder that can be made")
    plan, skipped = plan_trials(list(args.tasks), args.trials, args.perturb)
    if skipped:
        print(f"perturbation {args.perturb!r} does not apply to: {', '.join(skipped)} (skipped)")
    if not plan:
        print("no trials to run")
        return 2
    folder = args.out or Path("runs") / "eval" / f"{args.policy}-{args.perturb}{'-dvl' if args.dvl_dropout else ''}"
    try:
        store = evaluate(args.policy, plan, folder, args.perturb, args.dvl_dropout, args.workers, not args.no_progress)
    except RunFolderMismatchError as exc:
        raise SystemExit(f"aquawam eval: --out {exc}") from None
    recs = records_for(store, plan, args.judge)
    print(format_table(recs, args.policy))
    for (task, trial), message in store.errors:
        print(f"{task} #{trial}: not run to the end, not recorded ({message})")
    print(f"judge {args.judge}; records in {folder}")
    grasp = grasp_breakdown(store, recs) if any(r.family == "grasping" for r in recs) else None
    if grasp:
        print("grasp trials: " + ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in grasp.items()))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        doc = {"summary": {**summary(recs), "policy": args.policy, "judge": args.judge,
                           "perturbation": args.perturb, "dvl_dropout": args.dvl_dropout, "grasp_breakdown": grasp},
               "trials": [asdict(r) for r in recs]}
        atomic_write_text(args.json, json.dumps(doc, indent=1) + "\n")
        print(f"wrote {args.json}")
    by_key = {r.key: r for r in store.load()}
    for task, trial in args.plot:
        rec = by_key.get((task, trial))
        if rec is None:
            print(f"--plot {task}:{trial}: no such trial in {folder}")
            continue
        out = trace_plot(store, rec, folder / "plots" / trajectory_name(task, trial).replace(".npz", ".png"))
        print(f"wrote {out}")
    if store.errors:
        print(f"{len(store.errors)} trial(s) raised and are not in the table; run the same command again to retry them")
        return 1
    return 0
