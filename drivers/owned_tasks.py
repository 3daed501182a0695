"""The named tasks an autopilot link owns inside its TaskGroup (structured concurrency: no orphan tasks)."""

from __future__ import annotations

import asyncio
import contextlib


class OwnedTasks:
    """Spawns named tasks in one TaskGroup entered on the owner's exit stack; `cancel_all` ends them so
    the group can close when the owner's context exits."""

    def __init__(self) -> None:
        self._group: asyncio.TaskGroup | None = None
        self._children: set[asyncio.Task] = set()

    async def open(self, stack: contextlib.AsyncExitStack) -> None:
        self._group = await stack.enter_async_context(asyncio.TaskGroup())

    def spawn(self, coroutine, name: str) -> None:
        assert self._group is not None, "spawn before open"
        task = self._group.create_task(coroutine, name=name)
        self._children.add(task)
        task.add_done_callback(self._children.discard)

    def cancel_all(self) -> None:
        for task in list(self._children):
            task.cancel()
