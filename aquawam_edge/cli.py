"""The `aquawam` command: sub-commands are loaded lazily, so the runtime stays lean.

Each entry names a module with ``add_arguments(parser)`` and ``run(args) -> int``, and the extra
that module needs; a sub-command whose extra is missing says which to install.
"""

from __future__ import annotations

import argparse
import importlib
import sys

#: name -> (module, one-line help, extra it needs or None)
SUBCOMMANDS: dict[str, tuple[str, str, str | None]] = {
    "identify": ("sim.identify", "step-response identification of the simulated vehicle", "sim"),
    "run": ("aquawam_edge.run_cli", "fly the runtime through the MAVLink bridge (--connect URL)", "bridge"),
    "demo": ("benchmarks.demo", "the shipped bundle flies the SITL over MAVLink and in process, judged", "sim"),
    "eval": ("benchmarks.eval_tasks", "run a policy on the benchmark's 20 tasks, judge and tabulate", "sim"),
    "check-bundle": ("aquawam_edge.check_bundle", "verify a model bundle", None),
    "train": ("export.cli_train", "train the predictor, estimator and outcome head", "train"),
    "export": ("export.cli_export", "export trained networks to a verified ONNX bundle", "train"),
    "bench": ("benchmarks.latency", "latency of a decision and of imagine(), onnxruntime against torch eager", None),
    "collect": ("export.collect", "record play, expert demonstrations and blind flights as a resumable dataset", "sim"),
    "sitl": ("sim.sitl", "the simulated vehicle behind ArduSub MAVLink, an A50 DVL and cameras", "sim"),
}


def _load(name: str):
    module, _, extra = SUBCOMMANDS[name]
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        top = (exc.name or "").split(".")[0]
        if extra and top not in {"aquawam_edge", "sim", "export", "firmware_bridge", "benchmarks"}:
            raise SystemExit(
                f"aquawam {name}: needs the '{extra}' extra ({exc.name} is not installed); "
                f"install it with: pip install 'aquawam-edge[{extra}]'"
            ) from None
        raise


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(prog="aquawam", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_text, _) in SUBCOMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    if not argv or argv[0] in {"-h", "--help"} or argv[0] not in SUBCOMMANDS:
        parser.parse_args(argv)  # prints help or the error for an unknown command
        parser.print_help()
        return 2
    name = argv[0]
    mod = _load(name)
    sp = argparse.ArgumentParser(prog=f"aquawam {name}", description=SUBCOMMANDS[name][1])
    mod.add_arguments(sp)
    args = sp.parse_args(argv[1:])
    return int(mod.run(args) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
