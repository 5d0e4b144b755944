"""The type comparison behind the SDK-against-OpenAPI check: it sees a changed type, and not a
different spelling of the same one."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, Field
from schema_types import property_types, type_of


class Server(BaseModel):
    count: int = Field(ge=3, le=64)
    velocity: list[Annotated[float, Field(ge=-100)]] = Field(min_length=2, max_length=2)
    seed: int | None = None
    command: Literal["left", "right"]
    timings: dict[str, float]


class Client(BaseModel):
    count: int
    velocity: tuple[float, float]
    seed: int | None = None
    command: Literal["right", "left"]
    timings: dict[str, float]


def test_the_same_types_spelt_otherwise_compare_equal() -> None:
    assert property_types(Client.model_json_schema()) == property_types(Server.model_json_schema())
    cameras = {
        "type": "object",
        "properties": {
            "cam_f0": {"type": "string", "anyOf": [{"contentMediaType": "image/jpeg"}]},
            "cam_l0": {"type": "string", "contentEncoding": "base64"},
        },
        "additionalProperties": False,
    }
    assert type_of(cameras) == type_of(
        {"type": "object", "additionalProperties": {"type": "string"}}
    )


def test_a_changed_type_is_seen() -> None:
    class Wrong(BaseModel):
        count: float
        velocity: list[float]
        seed: int
        command: Literal["left", "right", "up"]
        timings: dict[str, int]

    server, wrong = (
        property_types(Server.model_json_schema()),
        property_types(Wrong.model_json_schema()),
    )
    assert [name for name in server if server[name] != wrong[name]] == list(server)
