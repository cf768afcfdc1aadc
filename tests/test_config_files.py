"""Every shipped config file builds, passes the pre-run checks and has only known fields."""

import importlib
from pathlib import Path

import pytest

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

