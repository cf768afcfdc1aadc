"""The ablation runner's variants and overrides (the runs themselves are experiments)."""

import pytest

from experiments import ablation_plan as ablations
from experiments.configs import quick


def test_variants_cover_the_papers_ablations():
    views = ablations.variants("views", (1, 3, 7))
    assert [v[1]["model.num_views"] for v in views] == [1, 3, 7]
    assert all(shares for _, _, shares in views)  # stage 1 does not depend on m
    branch = ablations.variants("query_branch")
    assert [o["model.pose.use_query_branch"] for _, o, _ in branch] == [True, False]
    assert [o["data.regime"] for _, o, _ in ablations.variants("regime")] == ["N", "D"]
    assert [o["method"] for _, o, _ in ablations.variants("baseline")] == ["method", "baseline"]
    with pytest.raises(ValueError, match="views"):
        ablations.variants("colour")


def test_overrides_copy_and_reject_unknown_fields():
    base = quick.get_config()
    changed = ablations.apply_overrides(base, {"model.num_views": 5, "data.regime": "D"})
    assert changed.model.num_views == 5 and changed.data.regime == "D"
    assert base.model.num_views == 3 and base.data.regime == "N"
    with pytest.raises(KeyError, match="model.bogus"):
        ablations.apply_overrides(base, {"model.bogus": 1})
