"""Which runs of a sweep share one stage 1 (``workdir.copy_stage``), by rule.

A variant shares the first run's trained descriptor network when its overrides set at least
one field that only stage 2 reads (``STAGE2_FIELDS``) and nothing stage 1 reads (``method``
may be set, to "method"); the first variant shares too when any variant of the plan does,
so that all their seeds vary stage 2 only. A variant defined by its method alone (method
against baseline) or by a stage-1 field (``data.regime``) trains its own stage 1.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

# Config fields (and sections, by prefix) that stage 1 never reads.
STAGE2_FIELDS = ("pose.", "model.pose.", "model.num_views", "data.num_pose_labels",
                 "data.augment.flip_prob")


def is_stage2_field(path: str) -> bool:
    """Whether only stage 2 reads the dotted config ``path``."""
    return any(path == f or (f.endswith(".") and path.startswith(f)) for f in STAGE2_FIELDS)


def keeps_stage1(overrides: Mapping[str, Any]) -> bool:
    """Overrides that set a stage-2 field and leave everything stage 1 reads as it is."""
    rest = {k: v for k, v in overrides.items() if not is_stage2_field(k)}
    return len(rest) < len(overrides) and rest in ({}, {"method": "method"})


def plan_sharing(plan: Sequence[Mapping[str, Any]]) -> list[bool]:
    """For each variant's overrides (the first is the plan's reference): whether its runs
    reuse the first run's stage 1 (module docstring)."""
    shares = [keeps_stage1(o) for o in plan]
    if shares:
        shares[0] = shares[0] or any(shares[1:])
    return shares
