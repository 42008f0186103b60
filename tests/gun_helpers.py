"""Shared by the gun tests: a counter of the ties a firmware simulator really fired."""

from __future__ import annotations


class Fires:
    """Counts ``on_fire`` calls: the number of physical ties."""

    def __init__(self) -> None:
        self.count = 0

    def __call__(self) -> None:
        self.count += 1
