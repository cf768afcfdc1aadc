"""Every shipped config file builds, passes the pre-run checks and has only known fields."""

import importlib
from pathlib import Path

import pytest

from mvkp_jax.config_schema import check_known_fields, default_schema
from mvkp_jax.train.config_checks import validate_config

from mvkp_jax import configs

REPO = Path(__file__).resolve().parents[1]
CONFIGS = sorted(p.stem for p in (REPO / "mvkp_jax" / "configs").glob("*.py")
                 if p.stem != "__init__")


def test_every_shipped_config_is_named_and_has_its_path_under_experiments():
    assert sorted(configs.NAMES) == CONFIGS
    assert sorted(p.stem for p in (REPO / "experiments" / "configs").glob("*.py")
                  if p.stem != "__init__") == CONFIGS


@pytest.mark.parametrize("name", CONFIGS)
def test_config_file_is_valid(name):
    module = importlib.import_module(f"mvkp_jax.configs.{name}")
    config = module.get_config()
    assert importlib.import_module(f"experiments.configs.{name}").get_config() == config
    validate_config(config)
    check_known_fields(config.to_dict(), default_schema().to_dict(), source=name)

