r"""Make a category from ONE mesh (OBJ/GLB/PLY/STL/... that trimesh reads, any frame).

  python -m experiments.from_mesh --mesh=model.obj --category=mug --out=categories/mug \
      [--up=+y --front=+z] [--keypoints=kp.csv] [--mode=instance|category] \
      [--num_keypoints=10] [--seed=0] [--overwrite]
  python -m experiments.from_mesh --export_examples=meshes/   # meshes to try it on

It writes a category folder (``mvkp_jax.user_category.definition``): the mesh normalised
into the project's frame (+y up, front +x, centred, bounding-box diagonal 1), its keypoints,
schema and symmetry, and ``frame.png`` to check the axes. Without ``--up``/``--front`` the
axes are guessed (``mvkp_jax.user_category.frame``); with ``--up`` alone, only the front is.
``--keypoints`` is a CSV of ``name,x,y,z`` lines in the mesh file's own frame; without it
the keypoints are chosen on the surface (mirrored pairs on a left-right symmetric mesh).
``--mode=instance`` trains for this one object (small deformations), ``category`` for
objects like it (larger ones).

Register the folder, or a folder of such folders, on MVKP_CATEGORY_PATH and every command
takes the name: ``export MVKP_CATEGORY_PATH=categories`` then
``python -m experiments.train --config=... --config.category=mug --workdir=...``.

``--out`` must be new or empty, or a category folder this tool made (with ``--overwrite``,
which deletes only the files its manifest lists). User errors end as one line and exit
status 2 (``--verbose``: with the traceback).
"""

from __future__ import annotations

import json

from absl import app, flags

from mvkp_jax import cli


def _define_flags() -> None:
    """The command line (defined only when run as a program, as ``make_data``'s)."""
    flags.DEFINE_string("mesh", None, "The mesh file (any format trimesh reads).")
    flags.DEFINE_string("category", None, "The new category's name (lower-case identifier).")
    flags.DEFINE_string("out", None, "The category folder to write.")
    flags.DEFINE_string("up", None, "The mesh's up axis: +x, -x, +y, -y, +z or -z "
                        "(default: guessed).")
    flags.DEFINE_string("front", None, "The mesh's front axis (needs --up; default: guessed).")
    flags.DEFINE_string("keypoints", None, "CSV of name,x,y,z keypoints in the mesh's own "
                        "frame (default: chosen on the surface).")
    flags.DEFINE_enum("mode", "instance", ["instance", "category"], "instance: this one "
                      "object (small deformations); category: objects like it (larger).")
    flags.DEFINE_integer("num_keypoints", 10, "Automatic keypoints to choose.", lower_bound=2)
    flags.DEFINE_integer("seed", 0, "Seed of the automatic keypoints' first point.")
    flags.DEFINE_bool("overwrite", False, "Replace a category folder this tool made.")
    flags.DEFINE_string("export_examples", None, "Write example meshes (OBJ) to this folder "
                        "and exit.")
    flags.adopt_module_key_flags(cli)  # --verbose in --help


def _train_hint(name: str, root: str, flip_allowed: bool) -> str:
    flip = "" if flip_allowed else (" --config.data.augment.flip_prob=0"
                                    " --config.pose.test_time_flip=False")
    return (f"export MVKP_CATEGORY_PATH={root}; python -m experiments.train "
            f"--config=experiments/configs/quick.py --config.category={name}{flip} "
            f"--workdir=runs/{name}")


def main(argv):
    if len(argv) > 1:
        raise app.UsageError(f"unexpected arguments: {argv[1:]}")
    f = flags.FLAGS
    from mvkp_jax.user_category import create, examples

    if f.export_examples:
        try:
            paths = examples.export_examples(f.export_examples)
        except FileExistsError as err:
            raise app.UsageError(str(err)) from None
        print(json.dumps({"exported": [str(p) for p in paths]}))
        return
    missing = [n for n in ("mesh", "category", "out") if not getattr(f, n)]
    if missing:
        raise app.UsageError("need " + ", ".join(f"--{n}" for n in missing)
                             + " (or --export_examples=DIR)")
    try:
        made = create.create_category(f.mesh, f.category, f.out, up=f.up, front=f.front,
                                      keypoints_csv=f.keypoints, mode=f.mode,
                                      num_keypoints=f.num_keypoints, seed=f.seed,
                                      overwrite=f.overwrite)
    except ValueError as err:
        raise app.UsageError(str(err)) from None
    d = made.definition
    print(json.dumps({
        "category": d.name, "out": str(d.root), "mode": d.mode,
        "frame": {k: d.raw["frame"][k] for k in ("up", "front", "guessed")},
        "keypoints": list(d.schema.names), "pairs": [list(p) for p in d.pairs],
        "symmetry": d.symmetry, "preview": str(d.root / "frame.png"),
        "train": _train_hint(d.name, str(d.root), bool(d.symmetry["flip_allowed"]))},
        indent=1))


if __name__ == "__main__":
    _define_flags()
    cli.run(main)
