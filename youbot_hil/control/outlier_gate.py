"""The D9 outlier gate, shared by the STKF and the Broyden baseline (docs/control.md, D9).

A sample whose normalised innovation is above the limit is refused, unless `persist` such
samples came in a row: that is a change, not a glitch, and from that sample on the next `hold`
samples are all taken, so that the estimate can converge to the new Jacobian (a confident
estimate alternates samples below and above the limit while it does).
"""

from __future__ import annotations


class OutlierGate:
    """admit(statistic) -> take the sample or not; the state of one estimator's gate."""

    def __init__(self, limit: float, persist: int, hold: int) -> None:
        self.limit = limit
        self.persist = persist
        self.hold = hold
        self.reset()

    def reset(self) -> None:
        """Forget the samples seen (an estimator's reset)."""
        self._over = 0
        self._open = 0

    def admit(self, statistic: float) -> bool:
        """True to take the sample whose normalised innovation is `statistic`."""
        if self._open > 0:  # a change was seen: its next samples are all taken
            self._open -= 1
            return True
        if statistic <= self.limit:
            self._over = 0
            return True
        self._over += 1
        if self._over < self.persist:
            return False
        self._open = self.hold  # the persist-th in a row: a change
        return True
