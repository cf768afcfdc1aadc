"""What each ablation runs: variants as config overrides (no flags: importable anywhere)."""

ABLATIONS = ("views", "query_branch", "regime", "baseline")


def variants(ablation: str, views=(1, 2, 3, 4, 5, 6, 7)) -> list[tuple[str, dict, bool]]:
    """(name, config overrides, shares stage 1 with the first variant) for an ablation."""
    if ablation not in ABLATIONS:
        raise ValueError(f"unknown ablation {ablation!r}; valid: {ABLATIONS}")
    if ablation == "views":
        return [(f"m={m}", {"model.num_views": int(m)}, True) for m in views]
    if ablation == "query_branch":
        return [("with L(I2)", {"model.pose.use_query_branch": True}, True),
                ("without L(I2)", {"model.pose.use_query_branch": False}, True)]
    if ablation == "regime":
        return [("N", {"data.regime": "N"}, False), ("D", {"data.regime": "D"}, False)]
    return [("method", {"method": "method"}, False), ("baseline", {"method": "baseline"}, False)]


def apply_overrides(config, overrides: dict):
    """A copy of ``config`` with dotted-path ``overrides`` set (unknown paths raise)."""
    config = config.copy_and_resolve_references()
    for dotted, value in overrides.items():
        node = config
        *path, leaf = dotted.split(".")
        for key in path:
            node = node[key]
        if leaf not in node:
            raise KeyError(f"config has no field {dotted!r}")
        node[leaf] = value
    return config
