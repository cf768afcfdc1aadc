"""A category from one mesh (mvkp_jax.user_category, experiments.from_mesh): the frame and
normalisation recovered from rotated and scaled files, keypoints on the surface, mirrored
pairs, deformed instances that keep their keypoints, the registry and the command line."""

import itertools
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from mvkp_jax import geometry
from mvkp_jax.keypoints import get_schema
from mvkp_jax.shapes import get_family, template_instance
from mvkp_jax.shapes.table import CORNER_SIGNS
from mvkp_jax.user_category import (auto_keypoints, create, definition, examples, family,
                                    frame, mirror, registry)

REPO = Path(__file__).resolve().parents[1]


def _moved(mesh: trimesh.Trimesh, rotation: np.ndarray, scale: float = 1.0,
           shift=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    """``mesh`` given in another frame: p -> scale * rotation @ p + shift."""
    t = np.eye(4)
    t[:3, :3] = scale * np.asarray(rotation)
    t[:3, 3] = shift
    out = mesh.copy()
    out.apply_transform(t)
    return out


def _proper_signed_permutations():
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            m = np.zeros((3, 3))
            m[np.arange(3), perm] = signs
            if np.linalg.det(m) > 0:
                yield m


@pytest.fixture(scope="module")
def meshes():
    return examples.example_meshes()


def test_axes_up_z_front_minus_y_is_the_pascal_frame():
    # Pascal3D+'s object frame is z up with the front toward -y: its rotation into the
    # project's frame is the inverse of geometry's ShapeNet-to-Pascal matrix.
    r = frame.rotation_from_axes(frame.parse_axis("+z"), frame.parse_axis("-y"))
    np.testing.assert_array_equal(r, geometry.SHAPENET_TO_PASCAL.T)
    np.testing.assert_array_equal(frame.rotation_from_axes(frame.parse_axis("y"),
                                                           frame.parse_axis("+x")), np.eye(3))
    with pytest.raises(ValueError):
        frame.parse_axis("up")
    with pytest.raises(ValueError):
        frame.rotation_from_axes(frame.parse_axis("+y"), frame.parse_axis("-y"))


@pytest.mark.parametrize("k", range(4))
def test_given_axes_normalise_back_to_the_known_frame(meshes, k):
    # The table template is in the project frame already (centred, diagonal 1): moved into
    # another frame with a scale and an offset, the stated axes bring it back exactly.
    rot = list(_proper_signed_permutations())[5 * k + 1]
    moved = _moved(meshes["table"], rot, scale=7.3, shift=(1.0, -2.0, 0.5))
    up, front = rot @ [0.0, 1.0, 0.0], rot @ [1.0, 0.0, 0.0]
    norm = frame.normalisation(moved, up, front)
    back = frame.normalise(moved, norm)
    np.testing.assert_allclose(back.vertices, meshes["table"].vertices, atol=1e-9)
    lo, hi = back.bounds
    np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-12)
    assert np.linalg.norm(hi - lo) == pytest.approx(1.0)


def _check_guess(guess, mesh_name, rot):
    up, front = (frame.parse_axis(a) for a in examples.EXAMPLE_FRAMES[mesh_name])
    np.testing.assert_allclose(guess.up, rot @ up, atol=1e-3)
    if mesh_name == "vase":  # a surface of revolution: every horizontal front is right
        assert abs(float(guess.front @ (rot @ up))) < 1e-3
    elif mesh_name == "table":  # front-back symmetric: either sense is right
        np.testing.assert_allclose(np.abs(guess.front @ (rot @ front)), 1.0, atol=1e-3)
    else:
        np.testing.assert_allclose(guess.front, rot @ front, atol=1e-3)


# The rule's documented limit: a chair whose file has its back along the other
# conventional up axis rests as stably on its back (frame.py, "may need --up").
_CHAIR_ON_ITS_BACK = {("+z", "+y"), ("+y", "+z")}


@pytest.mark.parametrize("name", ["chair", "sofa", "table", "bed", "vase", "monitor", "desk"])
def test_guessed_frame_of_axis_aligned_files(meshes, name):
    up, front = (frame.parse_axis(a) for a in examples.EXAMPLE_FRAMES[name])
    tried = 0
    for rot in _proper_signed_permutations():
        if frame.axis_name(rot @ up) not in ("+y", "+z"):  # the two file conventions
            continue
        key = (frame.axis_name(rot @ up), frame.axis_name(rot @ front))
        guess = frame.guess_frame(_moved(meshes[name], rot, scale=3.0, shift=(0.2, 5, -1)))
        tried += 1
        if name == "chair" and key in _CHAIR_ON_ITS_BACK:
            assert not np.allclose(guess.up, rot @ up)  # still the limit: update the docs
            continue
        _check_guess(guess, name, rot)
    assert tried == 8


def test_given_up_alone_fixes_the_chair_on_its_back(meshes):
    # The documented way out of the limit above: --up alone, the front still guessed.
    for key in _CHAIR_ON_ITS_BACK:
        rot = next(r for r in _proper_signed_permutations()
                   if (frame.axis_name(r @ [0, 1, 0]), frame.axis_name(r @ [1, 0, 0])) == key)
        moved = _moved(meshes["chair"], rot, scale=2.0)
        guess = frame.guess_frame(moved, up=frame.parse_axis(key[0]))
        _check_guess(guess, "chair", rot)
        up, front, _ = create.resolve_frame(moved, key[0], None)
        np.testing.assert_allclose(front, rot @ [1.0, 0.0, 0.0])


@pytest.mark.parametrize("name", ["table", "bed", "monitor", "desk"])
@pytest.mark.parametrize("seed", [0, 1])
def test_guessed_frame_of_rotated_files(meshes, name, seed):
    rot = Rotation.random(random_state=seed).as_matrix()
    guess = frame.guess_frame(_moved(meshes[name], rot, scale=0.3, shift=(1, 2, 3)))
    assert not guess.axis_aligned
    _check_guess(guess, name, rot)


def test_mirror_symmetry_is_measured(meshes):
    chair = meshes["chair"]
    assert mirror.is_mirror_symmetric(chair, np.array([0.0, 0.0, 1.0]))  # left-right
    assert not mirror.is_mirror_symmetric(chair, np.array([1.0, 0.0, 0.0]))  # backrest
    # A reflection maps points back onto themselves when applied twice.
    p = np.random.default_rng(0).normal(size=(5, 3))
    n = np.array([1.0, 2.0, -0.5])
    np.testing.assert_allclose(mirror.reflect(mirror.reflect(p, n), n), p, atol=1e-12)


def test_automatic_keypoints_are_seeded_on_the_surface_and_mirrored(meshes):
    chair = meshes["chair"]
    a = auto_keypoints.choose_keypoints(chair, 10, left_right=True, seed=3)
    b = auto_keypoints.choose_keypoints(chair, 10, left_right=True, seed=3)
    np.testing.assert_array_equal(a.points, b.points)
    assert a.names == b.names and a.pairs == b.pairs
    assert len(a.points) == 10 and len(set(a.names)) == 10
    _, dist, _ = trimesh.proximity.closest_point(chair, a.points)
    assert dist.max() < 1e-9
    # Every point of the symmetric chair is off its mirror plane, so all come in pairs.
    assert len(a.pairs) == 5
    for left, right in a.pairs:
        np.testing.assert_allclose(a.points[right], a.points[left] * [1, 1, -1], atol=1e-9)
        assert a.names[left].replace("_left", "_right") == a.names[right]
    desk = frame.normalise(meshes["desk"], frame.normalisation(
        meshes["desk"], frame.parse_axis("+z"), frame.parse_axis("+y")))
    assert not mirror.is_mirror_symmetric(desk, np.array([0.0, 0.0, 1.0]))
    assert auto_keypoints.choose_keypoints(desk, 8, left_right=False, seed=0).pairs == ()


def _table_csv(path: Path, rot: np.ndarray, scale: float, shift) -> np.ndarray:
    """The table template's keypoints written in a moved frame; returns them (N, 3)."""
    inst = template_instance("table")
    moved = scale * inst.keypoints @ rot.T + np.asarray(shift)
    names = get_schema("table").names
    lines = ["name,x,y,z"] + [f"{n},{float(x)!r},{float(y)!r},{float(z)!r}"
                              for n, (x, y, z) in zip(names, moved)]
    path.write_text("\n".join(lines) + "\n")
    return inst.keypoints


@pytest.fixture(scope="module")
def table_category(tmp_path_factory, meshes):
    """A category made from the table in a z-up, front -x file, keypoints from a CSV."""
    root = tmp_path_factory.mktemp("table_cat")
    rot = frame.rotation_from_axes(frame.parse_axis("+z"), frame.parse_axis("-x")).T
    mesh_path = root / "table.obj"
    mesh_path.write_text(trimesh.exchange.obj.export_obj(
        _moved(meshes["table"], rot, 2.0, (3.0, 0.0, 1.0)), include_color=False))
    known = _table_csv(root / "kp.csv", rot, 2.0, (3.0, 0.0, 1.0))
    made = create.create_category(mesh_path, "usertable", root / "cat", up="+z", front="-x",
                                  keypoints_csv=root / "kp.csv", mode="category",
                                  preview=False)
    return made, known


def test_csv_keypoints_come_back_in_the_project_frame(table_category):
    made, known = table_category
    d = made.definition
    np.testing.assert_allclose(d.keypoints, known, atol=1e-6)
    assert d.schema.names == get_schema("table").names
    # table.py: corners (sx, sz) = CORNER_SIGNS; a left-right pair flips sz only.
    expected = {(i, j) for i, (sx, sz) in enumerate(CORNER_SIGNS) for j, (tx, tz)
                in enumerate(CORNER_SIGNS) if sz > 0 and (tx, tz) == (sx, -sz)}
    expected |= {(i + 4, j + 4) for i, j in expected}
    assert set(d.pairs) == expected
    # A rectangular table: mirror both ways, a half turn; the corners and feet are orbits.
    assert d.symmetry == {"azimuth_order": 2, "left_right": True, "front_back": True,
                          "flip_allowed": True}
    assert set(d.schema.part_groups) == {(0, 1, 2, 3), (4, 5, 6, 7)}


def test_csv_keypoints_off_the_surface_are_refused(tmp_path, meshes):
    mesh_path = tmp_path / "table.obj"
    mesh_path.write_text(trimesh.exchange.obj.export_obj(meshes["table"], include_color=False))
    _table_csv(tmp_path / "kp.csv", np.eye(3), 10.0, (0, 0, 0))  # other units
    with pytest.raises(ValueError, match="off the surface"):
        create.create_category(mesh_path, "badtable", tmp_path / "cat", up="+y", front="+x",
                               keypoints_csv=tmp_path / "kp.csv", preview=False)
    assert not (tmp_path / "cat").exists()


@pytest.mark.parametrize("mode", ["instance", "category"])
def test_deformed_instances_keep_their_keypoints_on_the_surface(table_category, mode):
    made, _ = table_category
    d = made.definition
    d = d.__class__(**{**d.__dict__, "mode": mode})
    template = family.build(d, family.TEMPLATE_PARAMS)
    np.testing.assert_allclose(template.keypoints, d.keypoints, atol=1e-9)
    moved = {}
    for style in ("near", "far"):
        for seed in range(3):
            inst = family.build(d, {"deformation": style, "seed": seed})
            _, dist, _ = trimesh.proximity.closest_point(inst.mesh, inst.keypoints)
            assert dist.max() < 1e-6
            lo, hi = inst.mesh.bounds
            assert np.linalg.norm(hi - lo) == pytest.approx(1.0)
            # Mirrored offsets keep the left-right symmetric table symmetric.
            assert mirror.is_mirror_symmetric(inst.mesh, np.array([0.0, 0.0, 1.0]),
                                              tolerance=0.02)
            moved.setdefault(style, []).append(np.abs(inst.keypoints - d.keypoints).mean())
    assert 0 < np.mean(moved["near"]) < np.mean(moved["far"])


def test_category_mode_deforms_more_than_instance_mode(table_category):
    d = table_category[0].definition
    spread = {}
    for mode in ("instance", "category"):
        dm = d.__class__(**{**d.__dict__, "mode": mode})
        spread[mode] = np.mean([np.abs(family.build(dm, {"deformation": "near", "seed": s})
                                       .keypoints - d.keypoints).mean() for s in range(4)])
    assert spread["category"] > 2 * spread["instance"]


def test_registered_category_is_found_by_name(table_category, monkeypatch):
    d = table_category[0].definition
    monkeypatch.delenv(registry.ENV_VAR, raising=False)
    with pytest.raises(ValueError, match="unknown category"):
        get_schema("usertable")
    registry.register(d.root)
    assert os.environ[registry.ENV_VAR].split(os.pathsep)[0] == str(d.root)
    assert get_schema("usertable") == d.schema
    fam = get_family("usertable")
    assert fam.version == d.version and fam.held_out_styles == ("far",)
    np.testing.assert_allclose(template_instance("usertable").keypoints, d.keypoints, atol=1e-9)
    params = fam.sample_params(np.random.default_rng(0), held_out=True)
    assert params["deformation"] == "far" and json.loads(json.dumps(params)) == params
    assert get_family("chair").name == "chair"  # built-ins untouched


def test_folder_of_folders_and_broken_ones(tmp_path, table_category, monkeypatch):
    d = table_category[0].definition
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "category.json").write_text("{not json")
    monkeypatch.setenv(registry.ENV_VAR, os.pathsep.join([str(tmp_path), str(d.root.parent)]))
    with pytest.warns(UserWarning, match="skipped"):
        found = registry.definitions()
    assert "usertable" in found


def _from_mesh(*args, env=None):
    return subprocess.run([sys.executable, "-m", "experiments.from_mesh", *map(str, args)],
                          cwd=REPO, capture_output=True, text=True, timeout=300, check=False,
                          env={**os.environ, "PYTHONPATH": str(REPO), **(env or {})})


def test_command_line_exports_creates_and_refuses(tmp_path):
    out = _from_mesh(f"--export_examples={tmp_path / 'meshes'}")
    assert out.returncode == 0, out.stderr[-2000:]
    assert sorted(p.name for p in (tmp_path / "meshes").iterdir()) == sorted(
        f"{n}.obj" for n in examples.EXAMPLE_FRAMES)
    again = _from_mesh(f"--export_examples={tmp_path / 'meshes'}")
    assert again.returncode == 2 and "already holds" in again.stderr

    cat = tmp_path / "cat"
    made = _from_mesh(f"--mesh={tmp_path / 'meshes' / 'monitor.obj'}", "--category=screen",
                      f"--out={cat}", "--num_keypoints=8")
    assert made.returncode == 0, made.stderr[-2000:]
    summary = json.loads(made.stdout)
    assert summary["frame"] == {"up": "+y", "front": "+z", "guessed": True}
    assert {p.name for p in cat.iterdir()} == {"category.json", "mesh.ply", "frame.png",
                                               "manifest.json"}
    assert definition.read_definition(cat).name == "screen"
    user_file = cat / "notes.txt"
    user_file.write_text("mine")
    refused = _from_mesh(f"--mesh={tmp_path / 'meshes' / 'monitor.obj'}",
                         "--category=screen", f"--out={cat}")
    assert refused.returncode == 2 and "--overwrite" in refused.stderr
    redone = _from_mesh(f"--mesh={tmp_path / 'meshes' / 'vase.obj'}", "--category=screen",
                        f"--out={cat}", "--overwrite")
    assert redone.returncode == 0, redone.stderr[-2000:]
    assert user_file.read_text() == "mine"  # not listed in the manifest: kept

    alien = tmp_path / "alien"
    alien.mkdir()
    (alien / "x.txt").write_text("x")
    bad = _from_mesh(f"--mesh={tmp_path / 'meshes' / 'vase.obj'}", "--category=vase2",
                     f"--out={alien}", "--overwrite")
    assert bad.returncode == 2 and "not made by" in bad.stderr
    assert [p.name for p in alien.iterdir()] == ["x.txt"]
    builtin = _from_mesh(f"--mesh={tmp_path / 'meshes' / 'vase.obj'}", "--category=chair",
                         f"--out={tmp_path / 'c2'}")
    assert builtin.returncode == 2 and "built-in" in builtin.stderr
