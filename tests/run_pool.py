"""A module's end-to-end runs started together in background threads, at most one per core at a
time, each awaited by the tests that read it.

A virtual-time run is the harness and the FSW process taking turns (about one core between them),
so on a host with cores to spare the runs a module needs can overlap. Only the runs the selected
tests of the module read are started (`wanted`). Timing-sensitive tests drain the pool first.
"""
from __future__ import annotations

import os
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, Callable, Hashable


def cores() -> int:
    return max(1, len(os.sched_getaffinity(0)))


def selected(request) -> list:
    """The selected tests of the requesting fixture's module, in the order they run."""
    return [item for item in request.session.items if getattr(item, "module", None) is request.module]


def wanted(request) -> set[str]:
    """The fixture names used by the selected tests of the requesting fixture's module."""
    return {name for item in selected(request) for name in getattr(item, "fixturenames", ())}


def param(item, name: str, default: Any = None) -> Any:
    """A selected test's parameter (default if it has none of that name)."""
    callspec = getattr(item, "callspec", None)
    return callspec.params.get(name, default) if callspec is not None else default


class RunPool:
    def __init__(self, workers: int | None = None) -> None:
        self.executor = ThreadPoolExecutor(max_workers=workers or cores())
        self.futures: dict[Hashable, Future] = {}

    def submit(self, key: Hashable, job: Callable[..., Any], *args: Any) -> None:
        self.futures[key] = self.executor.submit(job, *args)

    def get(self, key: Hashable) -> Any:
        """The job's result (its exception raised here, in the test that reads it)."""
        return self.futures[key].result()

    def drain(self) -> None:
        """Wait until every job started has ended, whatever its outcome (the tests reading it judge)."""
        for future in self.futures.values():
            future.exception()

    def close(self) -> None:
        self.executor.shutdown(wait=True, cancel_futures=True)
