"""One lookup for every component chosen by name in a config: losses, pose losses,
optimisers and schedules.

A name is either a key of the component's registry (``"contrastive"``) or an import path
``"package.module:callable"`` of a research component that lives outside this package. The
callable is imported and checked when the experiment starts, and keyword arguments are
validated against its signature, so a typo fails before any training.
"""

from __future__ import annotations

import functools
import importlib
import inspect
from collections.abc import Callable, Mapping
from typing import Any

from mvkp_jax.errors import ConfigError


def is_import_path(name: str) -> bool:
    return ":" in name


def short_name(name: str) -> str:
    """``"pkg.mod:my_loss"`` -> ``"my_loss"``; a registry name is returned unchanged."""
    return name.rsplit(":", 1)[-1] if is_import_path(name) else name


def resolve(name: str, registry: Mapping[str, Callable], kind: str) -> Callable:
    """The component ``name``: a registry entry, or the callable at ``module.path:attr``.

    Raises:
      ConfigError (a ValueError): unknown name (listing the valid ones), a module or attribute that cannot be
        imported, or an attribute that is not callable; each message names ``kind``.
    """
    if not is_import_path(name):
        if name not in registry:
            raise ConfigError(f"unknown {kind} {name!r}; valid names: {sorted(registry)} or an "
                             "import path 'package.module:callable'")
        return registry[name]
    module_name, _, attr = name.rpartition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as err:
        raise ConfigError(f"{kind} {name!r}: cannot import module {module_name!r} ({err})"
                         ) from err
    fn: Any = module
    for part in attr.split("."):
        fn = getattr(fn, part, None)
        if fn is None:
            raise ConfigError(f"{kind} {name!r}: module {module_name!r} has no {attr!r}")
    if not callable(fn):
        raise ConfigError(f"{kind} {name!r} is a {type(fn).__name__}, not a callable")
    return fn


def keyword_defaults(fn: Callable) -> dict[str, Any]:
    """Keyword-only parameters of ``fn`` with a default, and those defaults."""
    return {p.name: p.default for p in inspect.signature(fn).parameters.values()
            if p.kind is inspect.Parameter.KEYWORD_ONLY and p.default is not p.empty}


def accepted_keywords(fn: Callable) -> list[str] | None:
    """Names ``fn`` takes by keyword (None: it takes ``**kwargs``, so any name)."""
    params = inspect.signature(fn).parameters.values()
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params):
        return None
    return [p.name for p in params
            if p.kind in (inspect.Parameter.KEYWORD_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)]


def bind(fn: Callable, kwargs: Mapping[str, Any], *, kind: str, name: str) -> Callable:
    """``functools.partial(fn, **kwargs)`` after checking that ``fn`` takes every keyword."""
    accepted = accepted_keywords(fn)
    unknown = [] if accepted is None else sorted(set(kwargs) - set(accepted))
    if unknown:
        raise ConfigError(f"{kind} {name!r} got unknown hyper-parameters {unknown}; "
                         f"valid: {accepted}")
    return functools.partial(fn, **dict(kwargs))
