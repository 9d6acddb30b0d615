"""Actions to and from the unit box: the one pair of functions every part of r2bc scales actions with.

Networks (tanh) and sticks live in [-1, 1] per action element; a task's actions live in its own bounds
[low, high] (the robot tasks: m/s and rad/s in VMAS units). The learned policies, the experts, the simulated
person, the studio's page and the numpy runtime on the robots all scale with ``Bounds.to_unit`` and
``Bounds.from_unit``. They use only arithmetic, so they work on torch tensors and numpy arrays alike
(``r2bc.robot.runtime`` imports no torch). Where every bound is -1 and 1 both are the identity, bit for bit.
"""

from __future__ import annotations


class Bounds:
    """Per-element action bounds ``low``, ``high`` ([A] tensors or arrays), made once: scaling runs on every
    step of every rollout, so what it needs is computed here, not per call."""

    def __init__(self, low, high):
        self.low, self.high = low, high
        self.unit = bool((low == -1).all()) and bool((high == 1).all())
        """Every element is bounded by [-1, 1]: scaling is the identity."""
        self.mid, self.half = (high + low) / 2, (high - low) / 2

    def from_unit(self, u):
        """[-1, 1] per element (a tanh output, a stick) -> [low, high]."""
        return u if self.unit else self.mid + self.half * u

    def to_unit(self, action):
        """[low, high] per element -> [-1, 1]; the inverse of ``from_unit``."""
        return action if self.unit else (action - self.mid) / self.half
