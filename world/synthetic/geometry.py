"""Deprecated alias of :mod:`artemis.world.synthetic.polylines` (renamed for its job)."""

from artemis.core.deprecation import moved

moved(__name__, "artemis.world.synthetic.polylines")
