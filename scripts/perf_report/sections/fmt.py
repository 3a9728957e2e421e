"""Number and size formats the sections share."""

from __future__ import annotations

import math


def f1(x, nd=1, unit=""):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return f"{x:,.{nd}f}{unit}"


def size(b: float) -> str:
    for unit, scale in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if b >= scale:
            return f"{b / scale:,.2f} {unit}"
    return f"{b:.0f} B"


def pct(x, nd=1):
    return "n/a" if x is None else f"{100 * x:.{nd}f}%"


def verdict(ok: bool | None, by: str) -> str:
    """`by`: the margin when met, the shortfall when missed."""
    if ok is None:
        return "not measured"
    return f"**met**, margin {by}" if ok else f"**missed** by {by}"


def speed_by(sp: float, target: float) -> str:
    if sp >= target:
        return f"{sp / target:.2f}×"
    return f"{target / sp:.2f}× ({sp:.2f}× of {target:g}× reached)"


def median_range(x: dict, k: str, show) -> str:
    """A record's median of `k` (`open_time.summarise`), with the range over its rounds where
    there were several, each value through `show`."""
    got = [s[k] for s in x.get("samples") or [] if s.get(k) is not None]
    if len(got) < 2:
        return show(x[k])
    low, high = show(min(got)), show(max(got))
    unit = high.rpartition(" ")[2] if " " in high else None
    if unit and low.endswith(" " + unit):
        low = low.removesuffix(" " + unit)  # one unit for the range: 4.69–5.00 GiB
    return f"{show(x[k])} ({low}–{high})"
