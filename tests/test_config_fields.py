"""``python -m mvkp_jax.config_fields``: every field once, with its type, its default and the
comment beside it in ``mvkp_jax/configs/default.py``; docs/config_fields.md is its output."""

import collections
import re
import subprocess
import sys
from pathlib import Path

import ml_collections
import pytest

from mvkp_jax import config_fields
from mvkp_jax.config_constants import WARP_DEFAULTS
from mvkp_jax.config_schema import OPEN_SECTIONS
from mvkp_jax.configs import default

REPO = Path(__file__).resolve().parents[1]


def run_text(cwd: Path, *args: str) -> dict[str, list[tuple[str, str, str]]]:
    """The command's text output (run outside the checkout): {field: [(type, default,
    meaning), ...]}, a list so that a field printed twice shows."""
    proc = subprocess.run([sys.executable, "-m", "mvkp_jax.config_fields", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = proc.stdout.splitlines()
    assert len(lines) % 2 == 0 and all(m.startswith("    ") for m in lines[1::2])
    out = collections.defaultdict(list)
    for head, meaning in zip(lines[::2], lines[1::2]):
        path, kind, value = re.split(r"\s{2,}", head, maxsplit=2)  # columns: 2+ spaces
        out[path].append((kind, value, meaning.strip()))
    return out


@pytest.fixture(scope="module")
def default_fields(tmp_path_factory):
    return run_text(tmp_path_factory.mktemp("elsewhere"))


def leaf_paths(config: ml_collections.ConfigDict, prefix: str = "") -> list[str]:
    """Every leaf of ``config``, an open section counted as one."""
    out = []
    for key, value in config.items():
        path = prefix + key
        if isinstance(value, ml_collections.ConfigDict) and path not in OPEN_SECTIONS:
            out += leaf_paths(value, path + ".")
        else:
            out.append(path)
    return out


def test_every_field_appears_exactly_once(default_fields):
    expected = leaf_paths(default.get_config())
    assert len(expected) > 80
    assert sorted(default_fields) == sorted(expected)
    assert {p: len(v) for p, v in default_fields.items() if len(v) != 1} == {}


def test_known_fields_show_their_type_default_and_comment(default_fields):
    assert default_fields["data.image_size"] == [
        ("int", "96", "side of the square input images, pixels")]
    assert default_fields["data.augment.color_range"][0][:2] == ("tuple[float, float]",
                                                                 "(0.8, 1.2)")
    assert default_fields["pose.feature_cache_dtype"][0][:2] == ("str", "'float16'")
    assert default_fields["descriptor.schedule_kwargs"][0][:2] == (
        "dict", "{every: 0, factor: 0.1, warmup: 0}")
    # No trailing comment: the first sentence of the block above.
    assert default_fields["model.pose.part_dropout"][0][2] == (
        "Stage-2 training zeroes a part's maps (legs, seat or back, all views) per example "
        "with this probability (``correspondence.drop_keypoint_groups``).")


def test_quick_and_overrides_show_their_values(tmp_path):
    quick = run_text(tmp_path, "--config=quick", "--config.data.num_val=7")
    assert quick["data.image_size"][0][:2] == ("int", "64")       # quick.py sets it
    assert quick["data.num_train"][0][:2] == ("int", "3000")
    assert quick["data.num_val"][0][:2] == ("int", "7")           # the override
    assert quick["category"][0][:2] == ("str", "'chair'")          # default's
    assert quick["name"][0][:2] == ("str", "'quick'")


def test_the_page_is_a_fresh_generation():
    page = (REPO / "docs" / "config_fields.md").read_text()
    fresh = config_fields.render(config_fields.fields(default.get_config()), "markdown",
                                 config_name="default")
    assert page == fresh, f"docs/config_fields.md is stale: run {config_fields.DOC_COMMAND}"
    assert "| `data.image_size` | int | `96` | side of the square input images, pixels |" in page


SOURCE = '''
def get_config():
    c = Config()
    c.a = 1  # the end-of-line comment
    # First sentence, e.g. --config.b=2 stays in it. Second sentence.
    # 5 seeds: a measurement.
    c.b = 2  # wins over the block
    # The block's first sentence. 0: off.
    c.d = (1,
           2)
    c.e = 3
    # Not next to any assignment.

    c.f = 4
    c.g.h = 5  # a nested field
'''


def test_meaning_is_the_end_comment_else_the_first_sentence_above():
    found = {path: meaning for path, (_, meaning) in config_fields.meanings(SOURCE).items()}
    assert found == {"a": "the end-of-line comment", "b": "wins over the block",
                     "d": "The block's first sentence.", "g.h": "a nested field"}
    block = config_fields.meanings(SOURCE.replace("  # wins over the block", ""))["b"][1]
    assert block == "First sentence, e.g. --config.b=2 stays in it."


def test_markdown_cells_escape_outside_code():
    assert config_fields._cell("m*N maps in <workdir> | ``a*b``") == (
        "m\\*N maps in &lt;workdir> \\| ``a*b``")


def test_the_warp_section_holds_every_warp_default():
    # default.py spells the section out field by field, to comment each.
    assert dict(default.get_config().descriptor.warp) == WARP_DEFAULTS
