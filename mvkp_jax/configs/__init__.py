"""The shipped experiment configs: ``default`` (every field the code reads, CPU-sized) and
the configs built on it (``quick``, ``cpu_full``, ``paper``, ``smoke``, ...). Each module's
``get_config()`` returns an ``ml_collections.ConfigDict``; the entry points take one by name
(``--config=quick``) or by path (``--config=experiments/configs/quick.py``)."""

import pkgutil

NAMES = tuple(sorted(m.name for m in pkgutil.iter_modules(__path__)))
