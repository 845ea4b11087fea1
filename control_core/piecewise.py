"""A curve through measured points, interpolated linearly: the couch's velocity against the
drive request (paper 2.3.4, the look-up table of figure 1), and its inverse."""

from __future__ import annotations

from bisect import bisect_right
from collections.abc import Sequence


class PiecewiseLinear:
    """y(x) through the points ``(xs[i], ys[i])``, held at the end values outside them.

    Parameters
    ----------
    xs : sequence of float, at least 2, strictly increasing
    ys : sequence of float, the same length

    Raises
    ------
    ValueError
        Lengths differ, fewer than 2 points, or ``xs`` not strictly increasing.
    """

    def __init__(self, xs: Sequence[float], ys: Sequence[float]) -> None:
        if len(xs) != len(ys) or len(xs) < 2:
            raise ValueError(f"need two sequences of one length >= 2, got {len(xs)} and {len(ys)}")
        if any(b <= a for a, b in zip(xs, xs[1:], strict=False)):
            raise ValueError(f"the x values must be strictly increasing: {tuple(xs)}")
        self._xs = tuple(float(x) for x in xs)
        self._ys = tuple(float(y) for y in ys)
        self._slopes = tuple(
            (y1 - y0) / (x1 - x0)
            for x0, x1, y0, y1 in zip(self._xs, self._xs[1:], self._ys, self._ys[1:], strict=False)
        )

    def __call__(self, x: float) -> float:
        """y at ``x``; ``ys[0]`` before ``xs[0]`` and ``ys[-1]`` after ``xs[-1]``."""
        i = bisect_right(self._xs, x)
        if i == 0:
            return self._ys[0]
        if i == len(self._xs):
            return self._ys[-1]
        return self._ys[i - 1] + self._slopes[i - 1] * (x - self._xs[i - 1])

    def inverse(self) -> PiecewiseLinear:
        """x as a function of y (the same points swapped).

        Raises
        ------
        ValueError
            When ``ys`` is not strictly increasing (the curve has no inverse).
        """
        return PiecewiseLinear(self._ys, self._xs)
