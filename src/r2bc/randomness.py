"""Reproducible randomness that does not depend on the batch it is drawn in.

Two kinds, both keyed by explicit integers:
- counter-based hashes (``hash_uniform``, ``hash_normal``): the number for (key, step, row) is a pure function
  of those integers, so a minibatch draw or a simulated person's stick noise is the same in a batch of one
  episode or of a hundred, live or batched, resumed or not;
- one ``torch.Generator`` per training seed (``seed_streams``), for sequential draws (a method's exploration
  noise): training seed s draws from its own stream, so what it draws does not depend on which other seeds
  share the batch.
"""

from __future__ import annotations

import math

import torch


def _mix32(x: torch.Tensor) -> torch.Tensor:
    """A 32-bit integer hash (int64 tensors holding values below 2**32)."""
    x = ((x ^ (x >> 16)) * 0x45D9F3B) & 0xFFFFFFFF
    x = ((x ^ (x >> 16)) * 0x45D9F3B) & 0xFFFFFFFF
    return x ^ (x >> 16)


def hash_uniform(*keys) -> torch.Tensor:
    """Deterministic uniform numbers in [0, 1) from integer keys (tensors or ints, broadcast together)."""
    h = torch.zeros((), dtype=torch.long)
    for k in keys:
        h = _mix32((h * 0x9E3779B1 + (torch.as_tensor(k, dtype=torch.long) & 0xFFFFFFFF)) & 0xFFFFFFFF)
    return h.double() / 2**32


def hash_normal(*keys) -> torch.Tensor:
    """Deterministic standard normal numbers from integer keys (Box-Muller over two hashed uniforms)."""
    u1 = hash_uniform(0x51, *keys).clamp(min=2**-33)
    u2 = hash_uniform(0x52, *keys)
    return torch.sqrt(-2.0 * torch.log(u1)) * torch.cos(2 * math.pi * u2)


def seed_streams(salt: int, seeds: list[int], step: int) -> list[torch.Generator]:
    """One generator per training seed for one step (round) of a method: a function of (salt, seed, step) alone,
    so a resumed run draws the same numbers and a seed draws the same whatever seeds run beside it."""
    return [torch.Generator().manual_seed(int(hash_uniform(salt, s, step).item() * 2**52)) for s in seeds]


def per_seed(generators: list[torch.Generator], draw) -> torch.Tensor:
    """Stack ``draw(generator)`` over the seeds' generators: [S, ...]."""
    return torch.stack([draw(g) for g in generators])
