"""Every shipped config file builds, passes the pre-run checks, has only known fields, and
shrinks with ``:smoke``."""

import importlib
from pathlib import Path

import pytest

from experiments.configs import default
from mvkp_jax.config_schema import check_known_fields, default_schema
from mvkp_jax.train.config_checks import validate_config

CONFIGS = sorted(p.stem for p in (Path(__file__).resolve().parents[1] / "experiments" /
                                  "configs").glob("*.py") if p.stem != "__init__")


@pytest.mark.parametrize("name", CONFIGS)
def test_config_file_is_valid(name):
    module = importlib.import_module(f"experiments.configs.{name}")
    config = module.get_config()
    validate_config(config)
    check_known_fields(config.to_dict(), default_schema().to_dict(), source=name)


def test_demo_config_fine_tunes_and_shrinks():
    from experiments.configs import demo, quick

    config = demo.get_config()
    assert config.pose.finetune_encoder and not quick.get_config().pose.finetune_encoder
    small = demo.get_config("smoke")
    assert small.data.image_size == default.shrink(demo.get_config()).data.image_size < 64
    assert small.pose.finetune_encoder
    with pytest.raises(ValueError, match="unknown config argument"):
        demo.get_config("large")
