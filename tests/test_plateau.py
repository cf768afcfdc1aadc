"""train.plateau: when a loss leaves its initial plateau, on curves built by hand."""

import numpy as np
import pytest

from mvkp_jax import compare
from mvkp_jax.train import plateau


def _curve(escape: int | None, steps=np.arange(25, 5001, 25), level=73.6, noise=0.2, seed=0):
    """A fall from 77 to ``level`` by step 200, a flat noisy plateau, then (from ``escape``)
    a fall of 10 over 1,000 steps."""
    rng = np.random.default_rng(seed)
    loss = np.where(steps < 200, 77.0 - (77.0 - level) * steps / 200, level)
    if escape is not None:
        loss = loss - np.clip((steps - escape) / 1000.0, 0, None) * 10.0
    return steps, loss + rng.normal(0.0, noise, steps.shape)


@pytest.mark.parametrize("escape", [600, 825, 1750, 3000])
def test_the_escape_is_found_within_the_steps_a_3_percent_fall_takes(escape):
    steps, loss = _curve(escape)
    found = plateau.escape_step(steps, loss)
    # A fall of 10 per 1,000 steps reaches 3% of 73.6 (2.2) about 220 steps in; the
    # 4-record window (100 steps) starts up to 100 steps before that.
    assert escape + 100 <= found <= escape + 260


def test_a_flat_noisy_loss_never_escapes_and_an_unlogged_plateau_gives_none():
    for seed in range(5):
        assert plateau.escape_step(*_curve(None, seed=seed)) is None
    steps, loss = _curve(600, steps=np.arange(600, 5001, 25))  # logging began at 600
    assert plateau.escape_step(steps, loss) is None


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match="alike"):
        plateau.escape_step([1, 2, 3], [1.0, 2.0])
    with pytest.raises(ValueError, match="drop"):
        plateau.escape_step([1], [1.0], drop=1.5)


def test_run_escapes_per_stage_from_metrics_records():
    steps, loss = _curve(1000)
    records = ([{"stage": "descriptor", "step": 25, "loss": 0.2}]
               + [{"stage": "pose", "step": int(s), "loss": float(v)} for s, v in zip(steps, loss)]
               + [{"stage": "pose", "step": 1000, "acc_pi_6": 0.4}])  # an eval record
    out = plateau.run_escapes(records)
    assert set(out) == {"pose"}
    assert out["pose"]["escape_step"] == plateau.escape_step(steps, loss)
    assert out["pose"]["plateau_loss"] == pytest.approx(73.6, abs=0.1)
    assert out["pose"]["last_step"] == 5000
    run = compare.Run(name="a", path=None, config=None, metrics=records, reports={},
                      pictures={})
    html = compare.plateau_section([run])
    assert f"<td>{out['pose']['escape_step']}</td>" in html
    assert compare.plateau_section([compare.Run("b", None, None, [], {}, {})]) == ""
    short = [r for r in records if r["step"] < 200]  # stopped before the plateau
    assert plateau.run_escapes(short) == {}
