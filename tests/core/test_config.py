"""dataclass_from_dict: the one dict → frozen-dataclass builder every config uses."""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import pytest

from artemis.core.config import FeatureConfig, dataclass_from_dict


@dataclass(frozen=True)
class _Inner:
    pair: tuple[int, int] = (0, 0)
    names: tuple[str, ...] | None = None
    tags: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class _Outer:
    inner: _Inner = field(default_factory=_Inner)
    scale: float = 1.0


def test_builds_nested_dataclasses_and_tuples_from_json() -> None:
    data = json.loads('{"inner": {"pair": [1, 2], "names": ["a"], "tags": ["x"]}, "scale": 2}')
    built = dataclass_from_dict(_Outer, data)
    assert built == _Outer(_Inner(pair=(1, 2), names=("a",), tags=["x"]), scale=2)
    assert isinstance(built.inner.tags, list)  # only tuple fields become tuples
    assert dataclass_from_dict(_Outer, {}) == _Outer()


def test_unknown_keys_are_rejected_with_the_dotted_path() -> None:
    with pytest.raises(ValueError, match=r"_Outer\.inner: unknown field\(s\) \['size'\]"):
        dataclass_from_dict(_Outer, {"inner": {"size": 3}})
    with pytest.raises(ValueError, match=r"FeatureConfig: unknown field\(s\) \['radar'\]"):
        FeatureConfig.from_dict({"radar": {}})
    with pytest.raises(ValueError, match=r"_Outer\.inner: expected a dict"):
        dataclass_from_dict(_Outer, {"inner": [1]})


def test_feature_config_round_trips_through_json() -> None:
    cfg = FeatureConfig()
    assert FeatureConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
