"""Progress bars of long jobs (tqdm, on stderr): shown only when the caller asks and stderr is a terminal.

Library functions take `progress: bool = False`; the command line passes True unless `-q` is given, and tqdm
itself stays silent when stderr is not a terminal (a log file, a pipe, CI).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import TypeVar

from tqdm import tqdm

T = TypeVar("T")


def progress_bar(total: int | None, description: str, *, enabled: bool, unit: str = "step") -> tqdm:
    """A tqdm bar of `total` units (None: a counter); silent unless `enabled` and stderr is a terminal."""
    return tqdm(
        total=total,
        desc=description,
        unit=unit,
        disable=None if enabled else True,
        leave=False,
        dynamic_ncols=True,
    )


def bar_over(items: Iterable[T], bar: tqdm) -> Iterator[T]:
    """`items`, advancing `bar` by one as each is taken."""
    for item in items:
        yield item
        bar.update(1)
