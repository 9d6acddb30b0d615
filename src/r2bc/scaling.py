"""Actions to and from the unit box: the one pair of functions every part of r2bc scales actions with.

Networks (tanh) and sticks live in [-1, 1] per action element; a task's actions live in its own bounds
[low, high] (the robot tasks: m/s and rad/s in VMAS units). The learned policies, the experts, the simulated
person, the studio's page and the numpy runtime on the robots all scale with these two functions. They use
only arithmetic, so they work on torch tensors and numpy arrays alike (``r2bc.robot.runtime`` imports no torch).
Where every bound is -1 and 1 both are the identity, bit for bit.
"""

from __future__ import annotations


def is_unit(low, high) -> bool:
    """Every element is bounded by [-1, 1]: scaling is the identity. ``low``/``high``: [A] tensors or arrays."""
    return bool((low == -1).all()) and bool((high == 1).all())


def from_unit(u, low, high):
    """[-1, 1] per element (a tanh output, a stick) -> [low, high]. ``low``/``high``: [A] of u's kind."""
    if is_unit(low, high):
        return u
    return (high + low) / 2 + (high - low) / 2 * u


def to_unit(action, low, high):
    """[low, high] per element -> [-1, 1]; the inverse of ``from_unit``."""
    if is_unit(low, high):
        return action
    return (action - (high + low) / 2) / ((high - low) / 2)
