"""Deprecated alias of :mod:`artemis.model.forward_cli`, the ``artemis forward`` command."""

from artemis.core.deprecation import moved

moved(__name__, "artemis.model.forward_cli")
