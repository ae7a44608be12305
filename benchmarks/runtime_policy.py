"""The on-vehicle runtime as a benchmark policy: `aquawam eval --policy aquawam`
(:class:`export.runtime_policy.RuntimePolicy`, the planner in the loop in one process), and the
ablations of Table 4 under their own names, each on its own bundle: ``aquawam-<variant>`` flies
``AQUAWAM_BUNDLE`` when set, else ``models/aquawam-v1-<variant>`` (models/README.md "Ablations" says
how each is made). ``aquawam-amortized`` flies the bundle's amortized action heads in place of
imagination (aquawam_edge.amortized); the others plan as ``aquawam`` does, on their variant's networks.
"""

from __future__ import annotations

import os

from export.runtime_policy import DEFAULT_BUNDLE, ROOT, RuntimePolicy, _networks, default_bundle  # noqa: F401
from sim.policies import register

ABLATIONS = ("noplay", "notoken", "amortized")


def ablation_bundle(variant: str) -> str:
    """The bundle ``aquawam-<variant>`` flies: AQUAWAM_BUNDLE, else models/aquawam-v1-<variant>."""
    return os.environ.get("AQUAWAM_BUNDLE") or str(ROOT / "models" / f"aquawam-v1-{variant}")


def policy_bundle(policy: str) -> str | None:
    """The bundle a registered learned policy flies (the one its RuntimePolicy loads), None for the others."""
    if policy == "aquawam":
        return default_bundle()
    variant = policy.removeprefix("aquawam-")
    return ablation_bundle(variant) if policy.startswith("aquawam-") and variant in ABLATIONS else None


register("aquawam", RuntimePolicy)
for _variant in ABLATIONS:
    register(f"aquawam-{_variant}",
             lambda v=_variant: RuntimePolicy(ablation_bundle(v), amortized=v == "amortized"))
