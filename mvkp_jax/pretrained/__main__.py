r"""Export, list and describe model bundles (``mvkp_jax.pretrained``).

  python -m mvkp_jax.pretrained export --workdir=runs/pretrained/sofa --name=sofa \
      --out=mvkp_jax/assets/pretrained/sofa [--overwrite]
  python -m mvkp_jax.pretrained list
  python -m mvkp_jax.pretrained info chair          # or a bundle's folder

``info`` verifies the bundle's checksums and prints its provenance: config, commit, seeds,
figures, size. ``list`` names the shipped bundles with their README table row.
``export`` replaces an existing ``--out`` only with ``--overwrite`` and only when it is a
bundle this tool wrote. User errors end as one line and exit status 2.
"""

from __future__ import annotations

from absl import app, flags

from mvkp_jax import cli

_WORKDIR = flags.DEFINE_string("workdir", None, "export: the trained, evaluated workdir.")
_NAME = flags.DEFINE_string("name", None, "export: the model's name (default: its category).")
_OUT = flags.DEFINE_string("out", None, "export: the bundle folder to write (default: "
                           "mvkp_jax/assets/pretrained/<name>).")
_OVERWRITE = flags.DEFINE_bool("overwrite", False,
                               "export: replace an existing bundle this tool wrote.")
flags.adopt_module_key_flags(cli)

COMMANDS = ("export", "list", "info")


def _export(args: list[str]) -> None:
    from mvkp_jax.pretrained import find
    from mvkp_jax.pretrained.export import export

    if args:
        raise app.UsageError(f"export takes flags only; got {args}")
    if not _WORKDIR.value:
        raise app.UsageError("export needs --workdir")
    name = _NAME.value
    out = _OUT.value or (str(find.SHIPPED_DIR / name) if name else None)
    if not out:
        raise app.UsageError("export needs --out or --name")
    path = export(_WORKDIR.value, out, name=name, overwrite=_OVERWRITE.value)
    print(f"wrote {path}")


def _list(args: list[str]) -> None:
    from mvkp_jax.pretrained import describe, find, manifest

    if args:
        raise app.UsageError(f"list takes no arguments; got {args}")
    names = find.shipped_names()
    if not names:
        print(f"no model is shipped yet ({find.SHIPPED_DIR} holds no bundle)")
        return
    print(describe.TABLE_HEADER)
    for name in names:
        print(describe.table_row(manifest.read_manifest(find.SHIPPED_DIR / name)))


def _info(args: list[str]) -> None:
    from mvkp_jax.pretrained import describe
    from mvkp_jax.pretrained.find import verified_manifest

    if len(args) != 1:
        raise app.UsageError("info takes one model: a shipped name or a bundle folder")
    folder, manifest = verified_manifest(args[0])
    print(describe.info_text(manifest, str(folder)))


def main(argv: list[str]) -> None:
    if len(argv) < 2 or argv[1] not in COMMANDS:
        raise app.UsageError(f"give a command: {', '.join(COMMANDS)}")
    {"export": _export, "list": _list, "info": _info}[argv[1]](argv[2:])


if __name__ == "__main__":
    cli.run(main)
