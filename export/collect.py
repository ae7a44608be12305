"""`aquawam collect OUT`: the play recordings and demonstrations of Appendix D as a dataset folder.

Each episode is a pure function of the settings and its name, so a collection can stop anywhere
and resume: episodes already on disk are skipped, the rest are written atomically (a dot-named
temporary, then ``os.replace``), and the worker count changes nothing but the speed (DESIGN.md §11.10).
Trials: demonstrations use trials ``DEMO_TRIAL0 + i`` of the benchmark protocol itself (the
evaluation draws trials 0–39), play uses its own trial ranges with play's currents and efficiencies.
Blind flights (``--blind N --blind-bundle B``) are the runtime of bundle B flying with its DVL
withheld (export.play.blind); ``--extend`` adds them, or more of any kind, to a collection whose
other settings are the same.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import multiprocessing as mp
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from aquawam_edge.atomic import atomic_write, atomic_write_text
from aquawam_edge.cli_args import count, nonnegative_float, positive_float, positive_int
from aquawam_edge.errors import AquawamError
from export.dataset import EpisodeReadError, EpisodeSet, episode_files, read_settings, unreadable_episodes

#: first benchmark trial of each kind (the evaluation uses 0–39; these ranges never meet it)
TRIAL0 = {"demo": 1000, "play_ou": 10000, "play_scenes": 20000, "play_deploy": 30000, "play_grasp": 40000,
          "blind": 50000}
SETTINGS_FILE = "generator.json"
#: The dataset fingerprint of a complete collection; absent while one is incomplete or being written.
FINGERPRINT_FILE = "FINGERPRINT"
DEFAULT_COUNTS = {"play_ou": 60, "play_scenes": 40, "play_deploy": 40, "play_grasp": 480, "demo": 60, "blind": 0}
DEFAULT_SECONDS = {"play_ou": 90.0, "play_scenes": 90.0, "play_deploy": 90.0, "play_grasp": 40.0, "demo": 180.0,
                   "blind": 60.0}
#: Kinds added after collections were made: left out of the settings while their count is 0, so
#: those collections keep their settings (and resume). ``blind`` flies a bundle (blind_bundle).
LATER_KINDS = ("blind",)


class SettingsMismatchError(AquawamError, ValueError):
    """The folder holds a collection made with other settings: resume needs the same ones."""


@dataclass(frozen=True)
class CollectConfig:
    """counts: episodes per kind (``play_ou``, ``play_scenes``, ``play_deploy``, ``play_grasp``,
    ``demo``, ``blind``); seconds: the longest episode per kind (s; a demo runs its task to the end);
    seed: the root of every episode's seed; disturbance: play's currents and efficiencies;
    blind_bundle: the bundle whose runtime flies the ``blind`` episodes (export.play.blind)."""

    counts: dict = field(default_factory=lambda: dict(DEFAULT_COUNTS))
    seconds: dict = field(default_factory=lambda: dict(DEFAULT_SECONDS))
    seed: int = 0
    current_max_m_s: float = 0.15
    thruster3: tuple = (0.4, 1.0)
    others: tuple = (0.7, 1.0)
    p_nominal: float = 0.25
    top_share: float = 0.0
    blind_bundle: str = ""

    def __post_init__(self) -> None:
        unknown = set(self.counts) - set(TRIAL0)
        if unknown or any(int(n) < 0 for n in self.counts.values()):
            raise ValueError(f"counts: kinds must be among {sorted(TRIAL0)} with counts ≥ 0, got {self.counts}")
        unknown = set(self.seconds) - set(TRIAL0)
        if unknown:
            raise ValueError(f"seconds: unknown kinds {sorted(unknown)}")
        # one spelling of the settings, so equal collections hash equal: every kind, defaults filled in
        object.__setattr__(self, "counts", {k: int(self.counts.get(k, 0)) for k in TRIAL0})
        object.__setattr__(self, "seconds", {k: float(self.seconds.get(k, DEFAULT_SECONDS[k])) for k in TRIAL0})
        if not any(self.counts.values()):
            raise ValueError("nothing to collect: every episode count is 0")
        if any(self.seconds[k] < 5.0 for k, n in self.counts.items() if n > 0):
            raise ValueError(f"episodes must last at least 5 s (16 history + 20 horizon steps), got {self.seconds}")
        if not 0.0 <= self.top_share < 1.0:
            raise ValueError(f"top_share must be in [0, 1), got {self.top_share}")
        if self.counts["blind"] and not self.blind_bundle:
            raise ValueError("blind flights need the bundle that flies them (blind_bundle)")

    def settings(self) -> dict:
        """The JSON-able settings recorded in generator.json (and hashed into the fingerprint). Blind
        flights record their bundle's identity (``bundle_identity``), not where it lies: the same
        bundle in another folder flies the same episodes, so the dataset's fingerprint is the same."""
        d = dataclasses.asdict(self)
        d["thruster3"], d["others"] = list(self.thruster3), list(self.others)
        for k in LATER_KINDS:
            if not d["counts"][k]:
                del d["counts"][k], d["seconds"][k]
        if not d["top_share"]:  # the OU's full-thrust regime, added later: absent while 0, as before it
            del d["top_share"]
        if d["counts"].get("blind"):
            d["blind_bundle_identity"] = bundle_identity(self.blind_bundle)
        del d["blind_bundle"]
        return {"generator": "export.collect", "format": 1, **d}


#: Manifest entries that say when, from what and how well a bundle was made, not how its runtime flies.
_PROVENANCE = ("created_utc", "code_revision", "dataset_fingerprint", "parity")


def bundle_identity(folder: str | Path) -> str:
    """SHA-256 of what a bundle's runtime flies with: its manifest (every file's SHA-256, the layouts,
    the trust calibration, ...) less its provenance (``_PROVENANCE``). The same networks and
    calibration give the same identity wherever and whenever they were exported."""
    manifest = Path(folder) / "manifest.json"
    if not manifest.is_file():
        raise FileNotFoundError(f"blind flights: no bundle at {folder} ({manifest} is missing)")
    m = json.loads(manifest.read_text())
    if not isinstance(m, dict) or not isinstance(m.get("files"), dict):
        raise ValueError(f"blind flights: {manifest} is not a bundle manifest (no files)")
    flown = {k: v for k, v in m.items() if k not in _PROVENANCE}
    return hashlib.sha256(json.dumps(flown, sort_keys=True).encode()).hexdigest()


def config_from_settings(settings: dict, blind_bundle: str = "") -> CollectConfig:
    """The CollectConfig that a generator.json's settings were made from; blind_bundle: where the
    bundle of its blind flights lies (the settings hold its identity only)."""
    names = {f.name for f in dataclasses.fields(CollectConfig)} - {"blind_bundle"}
    return CollectConfig(**{k: v for k, v in settings.items() if k in names}, blind_bundle=blind_bundle)


def plan(cfg: CollectConfig) -> list[tuple[str, str, int]]:
    """Every episode of the collection as (name, kind, trial), in a fixed order."""
    return [(f"{kind}_{i:05d}", kind, TRIAL0[kind] + i) for kind in TRIAL0 for i in range(int(cfg.counts.get(kind, 0)))]


def plan_fingerprint(cfg: CollectConfig) -> str:
    """SHA-256 of the planned episode list and the settings: known before anything is simulated."""
    blob = json.dumps({"episodes": plan(cfg), "settings": cfg.settings()}, sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()


def episode_seed(cfg: CollectConfig, name: str) -> int:
    return int.from_bytes(hashlib.sha256(f"{cfg.seed}:{name}".encode()).digest()[:8], "little")


def write_atomic(path: Path, arrays: dict) -> None:
    """Write ``arrays`` as ``path`` (.npz) so that ``path`` either is complete or does not exist."""
    atomic_write(path, lambda f: np.savez(f, **arrays))


def _job(args: tuple[dict, str, str, int, str, str]) -> tuple[str, int, int]:
    """Simulate one episode and write it; (name, steps, closures). Runs in a worker process."""
    from export.play import GENERATORS, Disturbance  # noqa: PLC0415 - sim is imported in the workers

    settings, name, kind, trial, out, blind_bundle = args
    cfg = config_from_settings(settings, blind_bundle)
    rng = np.random.default_rng(episode_seed(cfg, name))
    dist = Disturbance(cfg.current_max_m_s, tuple(cfg.thruster3), tuple(cfg.others), cfg.p_nominal, cfg.top_share)
    extra = {"bundle": cfg.blind_bundle} if kind == "blind" else {}
    ep = GENERATORS[kind](rng, dist, trial, float(cfg.seconds.get(kind, 60.0)), **extra)
    write_atomic(Path(out) / f"{name}.npz", ep)
    return name, len(ep["states"]), len(ep["closure_steps"])


def _extends(old: dict, new: dict) -> bool:
    """``new`` plans every episode of ``old`` with the same settings, and more: counts grown (or a
    kind added, with its duration and, for blind flights, their bundle), nothing else changed."""
    added = {"blind_bundle_identity"} - set(old)
    if {k: v for k, v in new.items() if k not in ("counts", "seconds") and k not in added} != \
            {k: v for k, v in old.items() if k not in ("counts", "seconds")}:
        return False
    oc, nc, os_, ns = old["counts"], new["counts"], old["seconds"], new["seconds"]
    return all(nc.get(k, 0) >= n and ns.get(k) == os_[k] for k, n in oc.items() if n) and set(os_) <= set(ns)


def _check_settings(out: Path, settings: dict, extend: bool = False) -> bool:
    """Whether ``settings`` may collect into ``out``; True when they must be recorded there (a new
    folder, or extend: settings that plan more episodes than the folder's, ``_extends``; the
    episodes already there keep their names and content, each a function of its name). Writes
    nothing: ``collect`` records them once every other check has passed."""
    path = out / SETTINGS_FILE
    if not path.exists():
        return True
    old = read_settings(path)
    if old == settings:
        return False
    if extend and _extends(old, settings):
        return True
    diff = sorted(k for k in set(old) | set(settings) if old.get(k) != settings.get(k))
    hint = "" if extend else " (--extend adds episodes to a collection)"
    if "blind_bundle" in old:  # written before the settings held the bundle's identity, not its path
        hint += ("; its blind flights' settings name their bundle by path, as collections before "
                 "2026-12-24 did: it can be trained on as it is, not resumed or extended")
    raise SettingsMismatchError(f"{out} was collected with other settings (differing: {diff}); "
                                f"resume with the same ones or collect into a new folder{hint}")


def _check_planned(out: Path, names: list[str]) -> None:
    """Every episode file in ``out`` is one of the plan's: another (copied in, or of a larger
    collection) would enter the dataset and its fingerprint though the settings do not plan it."""
    planned = set(names)
    extra = [p.name for p in episode_files(out) if p.stem not in planned]
    if extra:
        raise SettingsMismatchError(
            f"{out}: {len(extra)} episode file(s) that these settings do not plan: {', '.join(extra[:3])}"
            f"{' …' if len(extra) > 3 else ''}; move them away, or collect with the settings that planned them")


def collect(out: str | Path, cfg: CollectConfig, workers: int = 1, progress: bool = True,
            limit: int | None = None, extend: bool = False) -> dict:
    """Collect (or resume) into ``out``; returns a summary with both fingerprints.

    limit: stop after this many new episodes (for tests and partial runs); the plan is unchanged.
    extend: the folder may hold a smaller collection with otherwise equal settings (``_extends``).
    The folder's FINGERPRINT file names the dataset only while it is complete: it is removed before
    anything is written and written again (atomically) once every planned episode is there.
    """
    from tqdm import tqdm  # noqa: PLC0415

    if limit is not None and limit < 0:
        raise ValueError(f"limit must be ≥ 0 (or None for no limit), got {limit}")
    planned = plan(cfg)  # never empty: CollectConfig refuses a collection of nothing
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    settings = cfg.settings()
    record = _check_settings(out, settings, extend)
    names = [n for n, _, _ in planned]
    _check_planned(out, names)
    _check_readable(out, [n for n in names if (out / f"{n}.npz").exists()])
    # every check passed: from here the folder changes
    (out / FINGERPRINT_FILE).unlink(missing_ok=True)  # stale from here on, whether or not this run finishes
    if record:
        atomic_write_text(out / SETTINGS_FILE, json.dumps(settings, indent=1, sort_keys=True))
    _remove_temporaries(out)  # a killed writer's: never an episode
    todo = [(n, k, t) for n, k, t in planned if not (out / f"{n}.npz").exists()]
    done_before = len(planned) - len(todo)
    if limit is not None:
        todo = todo[:limit]
    jobs = [(settings, n, k, t, str(out), cfg.blind_bundle) for n, k, t in todo]
    steps = closures = 0
    bar = tqdm(total=len(jobs), desc=f"collect {out.name}", unit="ep", disable=not progress)
    try:
        if workers > 1 and len(jobs) > 1:
            import export.play  # noqa: F401, PLC0415 - workers fork with the code the parent loaded, not later edits
            with mp.get_context("fork").Pool(min(workers, len(jobs))) as pool:
                for _, n, c in pool.imap_unordered(_job, jobs):
                    steps, closures = steps + n, closures + c
                    bar.update()
        else:
            for j in jobs:
                _, n, c = _job(j)
                steps, closures = steps + n, closures + c
                bar.update()
    except BaseException:
        # A worker's failure (a full disk) ends the pool with SIGTERM, which skips the other workers'
        # own clean-up: their half-written temporaries would hold the full disk until the next run.
        _remove_temporaries(out)
        raise
    finally:
        bar.close()
    summary = {"out": str(out), "planned": len(planned), "already_there": done_before, "written": len(jobs),
               "steps_written": steps, "closures_written": closures, "plan_fingerprint": plan_fingerprint(cfg)}
    if done_before + len(jobs) == len(planned):
        summary["dataset_fingerprint"] = EpisodeSet.load(out).fingerprint
        atomic_write_text(out / FINGERPRINT_FILE, summary["dataset_fingerprint"] + "\n")
    return summary


def _remove_temporaries(out: Path) -> None:
    """Remove the writers' temporaries (dot-files, written and then renamed: never episodes)."""
    for stale in out.glob(".*.tmp.npz"):
        stale.unlink(missing_ok=True)


def _check_readable(out: Path, names: list[str]) -> None:
    """Episodes already there count as done only if they read as episodes (the reader training uses;
    this writer's are atomic, so an unreadable one was put there by hand): EpisodeReadError names
    each, before anything is collected, rather than after the run."""
    bad = unreadable_episodes([out / f"{n}.npz" for n in names])
    if bad:
        raise EpisodeReadError(f"{out}: {len(bad)} episode file(s) that are not readable episodes: {'; '.join(bad[:3])}"
                               f"{' …' if len(bad) > 3 else ''}; move them away and run again to re-collect them")


def seconds_json(text: str) -> dict[str, float]:
    """``{"play_ou": 6}``: the longest duration per kind, s (the kinds are checked by CollectConfig)."""
    try:
        got = json.loads(text)
    except json.JSONDecodeError:
        got = None
    if not isinstance(got, dict) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                            and math.isfinite(v) for v in got.values()):
        raise argparse.ArgumentTypeError(f'a JSON object of kind: seconds (e.g. {{"play_ou": 6}}), got {text!r}')
    return {k: float(v) for k, v in got.items()}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d = CollectConfig()
    parser.add_argument("out", type=Path, help="dataset folder (created; an existing one is resumed)")
    for kind in TRIAL0:
        parser.add_argument(f"--{kind.replace('_', '-')}", type=count, default=d.counts[kind],
                            help=f"{kind} episodes (default {d.counts[kind]})")
    parser.add_argument("--seconds-scale", type=positive_float, default=1.0,
                        help="multiply every episode's longest duration (tiny test collections)")
    parser.add_argument("--seconds-json", type=seconds_json, default="{}",
                        help='longest duration per kind, s, as JSON (e.g. \'{"play_ou": 6}\'; after --seconds-scale)')
    parser.add_argument("--seed", type=int, default=d.seed)
    parser.add_argument("--top-share", type=nonnegative_float, default=0.0,
                        help="share of the OU play's regimes at full thrust along one axis (export.play.BodyOU; "
                             "default 0, models/README.md 'Full thrust along an axis in play')")
    parser.add_argument("--blind-bundle", default="models/aquawam-v1",
                        help="the bundle whose runtime flies the --blind episodes (its DVL withheld)")
    parser.add_argument("--extend", action="store_true",
                        help="add episodes to an existing collection (larger counts, otherwise the same settings)")
    parser.add_argument("--workers", type=positive_int, default=1, help="parallel simulator processes")
    parser.add_argument("--limit", type=count, help="stop after this many new episodes")
    parser.add_argument("--no-progress", action="store_true")


def config_from_args(args: argparse.Namespace) -> CollectConfig:
    d = CollectConfig()
    counts = {k: getattr(args, k) for k in TRIAL0}
    seconds = {k: round(v * args.seconds_scale, 3) for k, v in d.seconds.items()}
    seconds.update(args.seconds_json)
    return CollectConfig(counts=counts, seconds=seconds, seed=args.seed, top_share=args.top_share,
                         blind_bundle=args.blind_bundle if counts["blind"] else "")


def run(args: argparse.Namespace) -> int:
    try:  # the settings, checked before anything is simulated
        cfg = config_from_args(args)
        cfg.settings()  # a blind flight's bundle must exist and be readable
    except (ValueError, OSError) as exc:
        raise SystemExit(f"aquawam collect: {exc}") from None
    try:
        summary = collect(args.out, cfg, workers=args.workers, progress=not args.no_progress,
                          limit=args.limit, extend=args.extend)
    except AquawamError as exc:  # a collection with other settings there, an episode file that is not one
        raise SystemExit(f"aquawam collect: {exc}") from None
    except OSError as exc:  # a folder that cannot be written, a full disk: what was written is kept, resumable
        raise SystemExit(f"aquawam collect: {exc}; the episodes written so far are kept, run again to resume") from None
    print(json.dumps(summary, indent=1))
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m export.collect", description=__doc__.splitlines()[0])
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
