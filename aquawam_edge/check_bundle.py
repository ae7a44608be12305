"""`aquawam check-bundle PATH`: verify a model bundle and say exactly what does not match."""

from __future__ import annotations

import argparse
import json
import sys

from aquawam_edge.bundle import load_bundle, velocity_frame
from aquawam_edge.errors import BundleMismatchError, first_line


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", help="the bundle folder (holds manifest.json)")
    parser.add_argument("--no-sessions", action="store_true",
                        help="skip building an onnxruntime session per graph (faster, checks less)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")


def run(args: argparse.Namespace) -> int:
    try:
        bundle = load_bundle(args.path, open_sessions=not args.no_sessions)
    except BundleMismatchError as exc:
        return _refused(args, exc.path, exc.differences, str(exc))
    except (MemoryError, OSError, RecursionError) as exc:  # load_bundle names what it foresees; never a traceback
        line = f"{type(exc).__name__}: {first_line(exc)}"
        return _refused(args, args.path, [line], f"bundle {args.path} could not be checked: {line}")
    m = bundle.manifest
    if args.json:
        print(json.dumps({"ok": True, "path": str(bundle.root), "files": sorted(bundle.files),
                          "dataset_fingerprint": m["dataset_fingerprint"], "code_revision": m["code_revision"],
                          "trust": m.get("trust"), "estimator_velocity_frame": velocity_frame(m)}, indent=1))
        return 0
    print(f"bundle {bundle.root}: OK (format {m['format_version']}, code {str(m['code_revision'])[:12]}, "
          f"data {str(m['dataset_fingerprint'])[:16]}, created {m['created_utc']})")
    for f in sorted(bundle.files.values(), key=lambda f: f.name):
        print(f"  {f.name:28s} {f.role:17s} S={str(f.state_dim):4s} {f.dtype:8s} opset={f.opset}")
    print(f"  candidates: {bundle.candidates.shape[0]} candidate command sequences of {bundle.candidates.shape[1]} steps")
    print(f"  trust: {trust_line(m.get('trust'))}")
    frame = velocity_frame(m)
    print(f"  estimator: velocity {frame.replace('_', ' ')}"
          + ("; the runtime adds the current it measured while the DVL had bottom lock" if frame == "through_water" else ""))
    return 0


def _refused(args: argparse.Namespace, path: str, differences: list[str], message: str) -> int:
    if args.json:
        print(json.dumps({"ok": False, "path": str(path), "differences": differences}, indent=1))
    else:
        print(message, file=sys.stderr)
    return 1


def trust_line(trust: dict | None) -> str:
    """The trust statistic's calibration (export.trust_calibration) in one line. load_bundle has checked
    γ, κ, η, σ0; the statistics beside them are only reported, so a missing or odd one prints as '?'."""
    if not trust:
        return "not calibrated: the runtime's default κ, η (export with --data to calibrate)"
    delay = trust.get("detection_delay_s")
    line = f"γ {trust['gamma']:g}, κ {trust['kappa']:.3g}, η {trust['eta']:.3g}, σ0 {trust['sigma0']:g}"
    if "achieved_false_alarm_rate" in trust:
        line += (f"; false alarms {_fmt(trust['achieved_false_alarm_rate'], '.3f')} "
                 f"(stated {_fmt(trust.get('false_alarm_rate'), 'g')}) on {_fmt(trust.get('null_windows'), 'd')} "
                 f"null windows of {_fmt(trust.get('window_s'), 'g')} s")
    if delay is not None:
        line += (f", mean detection delay {_fmt(delay, '.1f')} s on {_fmt(trust.get('change_windows'), 'd')} "
                 "change windows")
    return line


def _fmt(value, spec: str) -> str:
    """``value`` in ``spec`` where it is a number of that kind; '?' where it is missing, its repr otherwise."""
    if value is None:
        return "?"
    try:
        return format(value, spec) if not isinstance(value, bool) else repr(value)
    except (TypeError, ValueError):
        return repr(value)
