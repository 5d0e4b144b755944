"""Deprecated module paths: an old path stays importable as the module that replaced it."""

from __future__ import annotations

import importlib
import sys
import warnings


def moved(old: str, new: str) -> None:
    """Make module ``old`` (the calling alias module's ``__name__``) the module ``new``: the
    import warns once (DeprecationWarning), and then every name, ``from old import x`` included,
    is ``new``'s own."""
    module = importlib.import_module(new)
    warnings.warn(f"{old} is deprecated; import {new} instead", DeprecationWarning, stacklevel=3)
    sys.modules[old] = module
