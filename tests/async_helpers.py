"""Bounded asyncio helpers shared by the link and mocap tests: nothing here can hang a test."""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Any


def run(fn: Callable[[], Awaitable[None]], timeout: float = 30.0) -> None:
    """Run one test coroutine on a fresh event loop, failing after ``timeout`` seconds."""

    async def main() -> None:
        await asyncio.wait_for(fn(), timeout)

    asyncio.run(main())


async def until(pred: Callable[[], bool], timeout: float = 5.0, poll_s: float = 0.005) -> bool:
    """Poll (bounded) until ``pred()`` holds; returns its last value."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        await asyncio.sleep(poll_s)
    return pred()


@contextlib.asynccontextmanager
async def started(thing: Any, *args: Any) -> AsyncIterator[None]:
    """``await thing.start(*args)`` (a link, a mocap source), then always ``await thing.stop()``."""
    await thing.start(*args)
    try:
        yield
    finally:
        await thing.stop()
