"""Module paths that moved stay importable, with a DeprecationWarning, as the module that
replaced them (``artemis.core.deprecation.moved``)."""

from __future__ import annotations

import importlib
import sys

import pytest

MOVED = {
    "artemis.model.evaluate": ("artemis.evaluate", "main"),
    "artemis.model.forward": ("artemis.model.forward_cli", "main"),
    "artemis.world.scoring.geometry": ("artemis.world.scoring.states", "box_polygon"),
}


@pytest.mark.parametrize("old", sorted(MOVED))
def test_an_old_path_warns_and_is_the_new_module(old: str, monkeypatch) -> None:
    new, name = MOVED[old]
    monkeypatch.delitem(sys.modules, old, raising=False)
    with pytest.warns(DeprecationWarning, match=f"{old} is deprecated; import {new} instead"):
        module = importlib.import_module(old)
    assert module is importlib.import_module(new)
    parent, _, leaf = old.rpartition(".")
    assert getattr(importlib.import_module(parent), leaf) is module
    namespace: dict = {}
    exec(f"from {old} import {name}", namespace)
    assert namespace[name] is getattr(module, name)
