"""Reading a request body under a deadline, and noticing a client that has gone.

The ``/plan`` route reads its body itself (after admission, see ``app.py``), so a client that
sends half a body and stalls gets 408 after ``read_timeout_s`` instead of holding its
connection. Once the body is in, :class:`DisconnectWatch` listens for the client going away
so that queued work of a vanished client is dropped before it starts.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
from collections.abc import Awaitable, Callable
from typing import Any

from artemis.service.errors import ApiError, ClientGone

Receive = Callable[[], Awaitable[dict[str, Any]]]


async def _read_all(receive: Receive) -> bytes:
    chunks: list[bytes] = []
    while True:
        message = await receive()
        if message["type"] == "http.disconnect":
            raise ClientGone("the client disconnected while sending the body")
        chunks.append(message.get("body", b""))
        if not message.get("more_body", False):
            return b"".join(chunks)


async def read_body(receive: Receive, timeout_s: float) -> bytes:
    """The whole body, or 408 ``read_timeout`` when it has not arrived within ``timeout_s``."""
    try:
        return await asyncio.wait_for(_read_all(receive), timeout_s)
    except asyncio.TimeoutError:
        raise ApiError(
            408,
            "read_timeout",
            f"request body: not received within {timeout_s:g} s",
            headers={"Connection": "close"},
        ) from None


class DisconnectWatch:
    """Sets ``gone`` (a thread-safe flag the worker checks) when the client disconnects."""

    def __init__(self, receive: Receive) -> None:
        self.gone = threading.Event()
        self._task = asyncio.ensure_future(self._watch(receive))

    async def _watch(self, receive: Receive) -> None:
        with contextlib.suppress(Exception):
            while (await receive())["type"] != "http.disconnect":
                pass
            self.gone.set()

    def stop(self) -> None:
        self._task.cancel()
