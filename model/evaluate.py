"""Deprecated alias of :mod:`artemis.evaluate`: ``artemis eval`` is an application (it plans
through the service and the SDK), so it lives beside ``artemis demo``, not in the model."""

import sys
import warnings

from artemis import evaluate

warnings.warn(
    "artemis.model.evaluate is deprecated; import artemis.evaluate instead",
    DeprecationWarning,
    stacklevel=2,
)
sys.modules[__name__] = evaluate
