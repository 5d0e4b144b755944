"""Deprecated alias of :mod:`artemis.world.scoring.states` (renamed for its job: state arrays
in the devkit's layout and the boxes and frames the scorer computes from them)."""

from artemis.core.deprecation import moved

moved(__name__, "artemis.world.scoring.states")
