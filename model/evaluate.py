"""Deprecated alias of :mod:`artemis.evaluate`: ``artemis eval`` is an application (it plans
through the service and the SDK), so it lives beside ``artemis demo``, not in the model."""

from artemis.core.deprecation import moved

moved(__name__, "artemis.evaluate")
