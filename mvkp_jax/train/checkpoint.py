"""Orbax checkpoints behind one small interface.

A checkpoint holds the train state pytree (params, other model state, optimiser state, step,
PRNG key data) as the ``state`` item and a JSON ``meta`` item (step, data position, resolved
config, the tracked metric). Saves go to a temporary directory that Orbax renames when complete,
so a run killed mid-save never leaves a checkpoint that restores as valid.

Layout (``workdir.stage_dir``): ``<workdir>/checkpoints/<stage>/<step>/`` for the last
``keep`` steps and
``<workdir>/checkpoints/<stage>_best/<step>/`` for the best one by a validation metric.
Each step directory also holds ``sha256.json``, the SHA-256 of every file Orbax wrote there;
a restore verifies those files first and names the step whose files changed or went missing
(a bit flip on disk otherwise restores silently with other numbers). A file it does not list
(a ``.DS_Store``, a note dropped there) is named in a warning and left alone, not taken for
corruption. Steps saved before checksums existed restore unverified.

``restore_best_or_last`` is the restore of a trained model: the best checkpoint, or, when
there is none or it does not restore, the stage's last one with a warning.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
from pathlib import Path
from typing import Any, Mapping

import jax
import orbax.checkpoint as ocp
from absl import logging

from mvkp_jax import atomic
from mvkp_jax import workdir as wd
from mvkp_jax.errors import CheckpointError  # noqa: F401 - its historical home

CHECKSUM_FILE = "sha256.json"


def _file_digests(step_dir: Path) -> dict[str, str]:
    """SHA-256 of every file under ``step_dir`` (relative path -> hex), the checksum excluded."""
    digests = {}
    for path in sorted(step_dir.rglob("*")):
        if path.is_file() and path.name != CHECKSUM_FILE:
            with open(path, "rb") as f:
                digests[path.relative_to(step_dir).as_posix()] = hashlib.file_digest(
                    f, "sha256").hexdigest()
    return digests


def write_checksums(step_dir: Path) -> None:
    """Record the digests of a finished step directory (atomically)."""
    atomic.write_json(step_dir / CHECKSUM_FILE, _file_digests(step_dir), indent=1,
                      sort_keys=True)


def verify_checksums(step_dir: Path, step: int) -> None:
    """Raise ``CheckpointError`` naming ``step`` when a file differs from its recorded digest."""
    path = step_dir / CHECKSUM_FILE
    if not path.exists():
        logging.info("%s has no %s (saved before checksums): restoring unverified", step_dir,
                     CHECKSUM_FILE)
        return
    try:
        expected = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise CheckpointError(f"checkpoint step {step} ({step_dir}): its {CHECKSUM_FILE} is "
                              f"unreadable ({err})") from err
    if not isinstance(expected, dict):
        raise CheckpointError(f"checkpoint step {step} ({step_dir}): its {CHECKSUM_FILE} holds "
                              f"a {type(expected).__name__}, not digests")
    actual = _file_digests(step_dir)
    extra = sorted(set(actual) - set(expected))
    if extra:  # not written by the save: nothing the restore reads is in doubt
        logging.warning("checkpoint step %d (%s) holds extra files its %s does not list, "
                        "ignored: %s", step, step_dir, CHECKSUM_FILE, ", ".join(extra[:5]))
    bad = sorted(name for name in expected if expected[name] != actual.get(name))
    if bad:
        raise CheckpointError(
            f"checkpoint step {step} ({step_dir}) fails its checksum: {', '.join(bad[:3])}"
            f"{' ...' if len(bad) > 3 else ''} changed or missing since it was saved; the "
            f"checkpoint is corrupt (delete {step_dir} to resume from an earlier step)")


def _manager(directory: Path, *, keep: int | None, create: bool = True
             ) -> ocp.CheckpointManager:
    options = ocp.CheckpointManagerOptions(
        max_to_keep=keep, create=create,
        # Synchronous saves: a step is durable when save() returns, so a kill right after a
        # save can never lose it, and nothing races with the next step's donated buffers.
        enable_async_checkpointing=False,
    )
    return ocp.CheckpointManager(directory.resolve(), options=options)


class Checkpointer:
    """Saves and restores one training stage's state under ``<workdir>/checkpoints/<stage>``."""

    def __init__(self, workdir: str | os.PathLike, stage: str, *, keep: int = 2):
        self.directory = wd.stage_dir(Path(workdir).resolve(), stage)
        self.best_directory = wd.stage_dir(Path(workdir).resolve(), stage, best=True)
        self._keep = keep
        self._last = None
        self._best = None
        self.best_value: float | None = None

    def _last_manager(self) -> ocp.CheckpointManager:
        if self._last is None:
            self._last = _manager(self.directory, keep=self._keep)
        return self._last

    def _best_manager(self) -> ocp.CheckpointManager:
        if self._best is None:
            self._best = _manager(self.best_directory, keep=1)
        return self._best

    def latest_step(self) -> int | None:
        """The newest complete checkpoint's step, or None."""
        if not self.directory.exists():
            return None
        return self._last_manager().latest_step()

    def save(self, step: int, state: Any, meta: Mapping[str, Any]) -> None:
        """Save ``state`` (a pytree of arrays) and ``meta`` (JSON-serialisable) at ``step``."""
        self._save(self._last_manager(), step, state, meta)

    def save_best(self, step: int, state: Any, meta: Mapping[str, Any], value: float,
                  *, mode: str = "min") -> bool:
        """Keep ``state`` as the best checkpoint if ``value`` beats the best so far."""
        better = (self.best_value is None
                  or (value < self.best_value if mode == "min" else value > self.best_value))
        if better:
            self.best_value = float(value)
            self._save(self._best_manager(), step, state, {**meta, "best_value": float(value)})
        return better

    @staticmethod
    def _save(manager: ocp.CheckpointManager, step: int, state: Any, meta: Mapping[str, Any]):
        step_dir = Path(manager.directory) / str(int(step))
        try:
            manager.save(int(step), args=ocp.args.Composite(
                state=ocp.args.StandardSave(state), meta=ocp.args.JsonSave(dict(meta))),
                force=True)
            manager.wait_until_finished()
        except Exception as err:  # Orbax wraps OS errors; a full disk must name the folder
            if isinstance(err, OSError) or "No space left" in str(err):
                raise OSError(getattr(err, "errno", None) or errno.ENOSPC,
                              f"saving checkpoint step {step} failed ({one_line(err)})",
                              str(step_dir)) from err
            raise
        if jax.process_index() == 0:
            with atomic.naming(step_dir / CHECKSUM_FILE):
                write_checksums(step_dir)

    def _open(self, *, best: bool, step: int | None) -> tuple[ocp.CheckpointManager, Path, int]:
        """(manager, directory, step) of an existing checkpoint (default: the latest)."""
        directory = self.best_directory if best else self.directory
        if not directory.exists():
            raise CheckpointError(f"no checkpoint directory {directory}")
        manager = _manager(directory, keep=None, create=False)
        step = manager.latest_step() if step is None else step
        if step is None:
            raise CheckpointError(f"no complete checkpoint in {directory}")
        return manager, directory, int(step)

    def restore(self, target: Any, *, step: int | None = None, best: bool = False,
                partial: bool = False) -> tuple[Any, dict[str, Any]]:
        """Restore into the structure of ``target`` (arrays or ShapeDtypeStructs);
        ``partial``: ``target`` names only some of the saved subtrees (e.g. ``{"params",
        "rest"}`` of a train state) and only those are read.

        Returns:
          (state, meta) of ``step`` (default: the latest, or the best with ``best=True``).
        Raises:
          CheckpointError: no checkpoint, or one that does not match ``target``.
        """
        manager, directory, step = self._open(best=best, step=step)
        verify_checksums(directory / str(step), step)
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, target)
        if partial:
            state_args = ocp.args.PyTreeRestore(
                item=abstract, partial_restore=True,
                restore_args=ocp.checkpoint_utils.construct_restore_args(abstract))
        else:
            state_args = ocp.args.StandardRestore(abstract)
        try:
            restored = manager.restore(step, args=ocp.args.Composite(
                state=state_args, meta=ocp.args.JsonRestore()))
        except Exception as err:  # Orbax raises many types; name the checkpoint instead.
            raise CheckpointError(
                f"checkpoint {directory / str(step)} could not be restored "
                f"({type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}); "
                "it is corrupt or was written by a different model configuration") from err
        if not best and self.best_directory.exists():
            try:
                self.best_value = self.read_meta(best=True).get("best_value")
            except CheckpointError:
                self.best_value = None
        return restored["state"], dict(restored["meta"])

    def restore_best_or_last(self, target: Any, *, partial: bool = False
                             ) -> tuple[Any, dict[str, Any], bool]:
        """(state, meta, best?) of the best checkpoint, else of the latest one (``partial``:
        as ``restore``).

        A best folder with no complete step, or whose step does not restore (corrupt,
        another model), falls back to the last checkpoint with a warning naming why.
        Raises:
          CheckpointError: neither restores (the best's error when there is no last one).
        """
        if self.best_directory.exists():
            try:
                state, meta = self.restore(target, best=True, partial=partial)
                return state, meta, True
            except CheckpointError as err:
                if not self.directory.exists():
                    raise
                logging.warning("the best checkpoint is unusable (%s): using the last "
                                "checkpoint of %s instead", err, self.directory)
        state, meta = self.restore(target, partial=partial)
        return state, meta, False

    def read_meta(self, *, best: bool = False, step: int | None = None) -> dict[str, Any]:
        """The JSON meta of a checkpoint without restoring its arrays."""
        manager, directory, step = self._open(best=best, step=step)
        try:
            return dict(manager.restore(step, args=ocp.args.Composite(
                meta=ocp.args.JsonRestore()))["meta"])
        except Exception as err:
            raise CheckpointError(f"checkpoint metadata in {directory / str(step)} is "
                                  f"unreadable ({type(err).__name__})") from err

    def close(self) -> None:
        for manager in (self._last, self._best):
            if manager is not None:
                manager.close()


def one_line(err: BaseException) -> str:
    """The first line of an error's message, or its type name."""
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def newest_config(workdir: str | os.PathLike, stages: tuple[str, ...]
                  ) -> tuple[dict[str, Any] | None, Path] | None:
    """The resolved config stored in the newest checkpoint of ``stages`` that records one
    (newest: by the time its step folder was written), and that step folder; None when no
    stage has a complete checkpoint, (None, newest step folder) when none records a config.

    Raises:
      CheckpointError: a checkpoint's metadata does not read.
    """
    found = []
    for stage in stages:
        checkpointer = Checkpointer(workdir, stage)
        for best in (False, True):
            directory = checkpointer.best_directory if best else checkpointer.directory
            if not directory.is_dir():
                continue
            try:
                _, _, step = checkpointer._open(best=best, step=None)
            except CheckpointError:
                continue  # no complete step
            found.append(((directory / str(step)).stat().st_mtime, directory / str(step),
                          checkpointer, best, step))
    if not found:
        return None
    found.sort(key=lambda item: item[0], reverse=True)
    for _, where, checkpointer, best, step in found:
        config = checkpointer.read_meta(best=best, step=step).get("config")
        if isinstance(config, dict):
            return config, where
    return None, found[0][1]
