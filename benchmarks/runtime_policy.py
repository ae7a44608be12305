"""The on-vehicle runtime as a benchmark policy: `aquawam eval --policy aquawam`
(:class:`export.runtime_policy.RuntimePolicy`, the planner in the loop in one process). Ablations
with their own bundles register as ``aquawam-<variant>`` when the bundle folder
``models/aquawam-v1-<variant>`` exists.
"""

from __future__ import annotations

from export.runtime_policy import DEFAULT_BUNDLE, ROOT, RuntimePolicy, _networks  # noqa: F401
from sim.policies import register

ABLATIONS = ("noplay", "notoken", "amortized")

register("aquawam", RuntimePolicy)
for _variant in ABLATIONS:
    _path = ROOT / "models" / f"aquawam-v1-{_variant}"
    if _path.exists():
        register(f"aquawam-{_variant}", lambda p=_path: RuntimePolicy(p))
