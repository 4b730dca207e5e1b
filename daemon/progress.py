"""Progress bars of the long commands, from tqdm: on stderr, only when stderr is a terminal.

A leaf module (imports nothing of intentd), so that every command, the sources' included, shows
progress the same way. ``--quiet`` turns it off process-wide (:func:`set_quiet`, called by the
command-line dispatcher); off a TTY (CI logs, pipes) tqdm is disabled and writes nothing.
"""

from __future__ import annotations

import sys
from collections.abc import Callable

from tqdm import tqdm

_state = {"quiet": False}


def set_quiet(quiet: bool) -> None:
    """Turn every bar of this process off (``--quiet``) or back on."""
    _state["quiet"] = bool(quiet)


def enabled() -> bool:
    """Whether bars are shown: not quiet, and stderr is a terminal."""
    isatty = getattr(sys.stderr, "isatty", None)
    return not _state["quiet"] and bool(isatty and isatty())


def bar(desc: str, total: float | None = None, *, unit: str = "it", **kwargs) -> tqdm:
    """A tqdm bar on stderr, disabled (a silent no-op) unless :func:`enabled`.

    Parameters
    ----------
    desc : str
        Label in front of the bar.
    total : float, optional
        Expected count (None: a counter without percentage).
    unit : str
        What is counted (``"sample"``, ``"window"``...).
    **kwargs
        Passed to :class:`tqdm.tqdm` (e.g. ``unit_scale``).
    """
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, disable=not enabled(),
                dynamic_ncols=True, **kwargs)


def reporter(label: str) -> Callable[[str, int, int], None]:
    """A ``progress(what, done, total)`` callback (the training search's and the report's)
    drawing one bar per run of calls with the same ``total``; ``what`` shows after the bar."""
    current: list[tqdm] = []

    def show(what: str, done: int, total: int) -> None:
        if current and (current[0].total != total or done < current[0].n):
            current.pop().close()
        if not current:
            current.append(bar(label, total))
        b = current[0]
        b.set_postfix_str(what, refresh=False)
        b.update(done - b.n)
        if done >= total:
            current.pop().close()

    return show


_steps: dict[str, tqdm] = {}


def step(label: str, frac: float) -> None:
    """Progress of one step measured in fractions 0..1 (calibration: record, load, train).

    The bar of ``label`` opens at the first call and closes at ``frac >= 1``; a new label closes
    the previous step's bar.
    """
    for other in [k for k in _steps if k != label]:
        _steps.pop(other).close()
    b = _steps.get(label)
    if b is None:
        b = _steps[label] = bar(label, 100, bar_format="{l_bar}{bar}| {elapsed}")
    b.update(round(100 * min(max(frac, 0.0), 1.0)) - b.n)
    if frac >= 1:
        _steps.pop(label).close()


__all__ = ["bar", "enabled", "reporter", "set_quiet", "step"]
