"""The multi-host flags of the entry points: ``--distributed``, ``--coordinator_address``,
``--num_processes``, ``--process_id`` (``mvkp_jax.train.sharding`` does the work).

    distributed.define_flags()          # at import of an absl entry point
    ...
    def main(argv):
        distributed.initialize_from_flags()   # before any JAX op
"""

from __future__ import annotations

from absl import flags

from mvkp_jax.train import sharding


def define_flags() -> None:
    """Define ``--distributed``, ``--coordinator_address``, ``--num_processes``, ``--process_id``.

    Call once from an absl entry point (a second call is a no-op), then
    ``initialize_from_flags()`` at the top of ``main``.
    """
    if "distributed" in flags.FLAGS:
        return
    flags.DEFINE_bool("distributed", False,
                      "Multi-host run: call jax.distributed.initialize (on SLURM, Open MPI or a "
                      "TPU/GKE cluster the other three flags are auto-detected).")
    flags.DEFINE_string("coordinator_address", None,
                        "host:port of process 0, e.g. 10.0.0.1:1234 (implies --distributed).")
    flags.DEFINE_integer("num_processes", None, "Number of processes (with a coordinator).")
    flags.DEFINE_integer("process_id", None, "This process's index in [0, num_processes).")


def initialize_from_flags() -> bool:
    """Initialise from the flags of ``define_flags``; True when distributed."""
    fl = flags.FLAGS
    if not (fl.distributed or fl.coordinator_address):
        return False
    sharding.initialize_distributed(fl.coordinator_address, fl.num_processes, fl.process_id)
    return True
