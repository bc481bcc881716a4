"""The curvature regularizer that resolves the centred-difference degrees of freedom.

Centred differences cannot see the checkerboards ``(-1)^i``, ``(-1)^j``, ``(-1)^(i+j)`` (Section
3.2's four free constants) and barely see frequencies near them, where noise is amplified without
bound. The regularizer

    R(h) = Σ (h[i-1] - 2 h[i] + h[i+1])²  along rows  +  the same along columns

is the squared second difference: its symbol ``16 sin⁴(ω/2)`` per axis is largest at ``ω = π`` and
vanishes to fourth order at ``ω = 0``, so it fixes the checkerboards and damps their neighbourhood
while leaving smooth surfaces (whose slopes the data determine) almost untouched. It does not fix
the mean: that remains a gauge.

Default weight. Quantizing a normal to ``b`` bits perturbs each decoded slope by about
``δ/√12`` with ``δ = 2/(2^b − 1)`` the code width (`quantization_step`), a noise variance of
``δ²/12``. The default weight is

    λ = δ² / 12 · max(σx, σy)²

— the slope noise variance expressed per unit of height curvature at the map's scale. A float map
(``δ = 0``) gets ``λ = 0``, the minimum-norm least-squares solution, exact on noise-free data.
"""

from __future__ import annotations

import numpy as np

from ._discretization import Discretization


#: The taps ``(offset, coefficient)`` of the second difference ``x[i-1] - 2 x[i] + x[i+1]``.
SECOND_DIFFERENCE = ((-1, 1.0), (0, -2.0), (1, 1.0))


def curvature_counts(disc: Discretization, mask: np.ndarray | None):
    """Which second differences count, along x and along y: those whose samples all lie inside
    `mask` and, unless the rule wraps around, inside the grid. `None` (no mask): every one that
    exists."""
    if mask is None:
        return None, None
    m = np.asarray(mask, dtype=bool)

    def along(axis: int) -> np.ndarray:
        counts = np.ones_like(m)
        for offset, _ in SECOND_DIFFERENCE:
            counts &= np.roll(m, -offset, axis)  # the sample e + offset is inside
            if not disc.periodic and offset:
                outside = [slice(None)] * 2
                outside[axis] = slice(-offset, None) if offset > 0 else slice(0, -offset)
                counts[tuple(outside)] = False
        return counts

    return along(-1), along(-2)


def default_weight(disc: Discretization, quantization_step: float) -> float:
    """``λ = δ²/12 · max(σx, σy)²`` for centred schemes, 0 otherwise (see the module docstring)."""
    if disc.scheme != "centred":
        return 0.0
    return quantization_step**2 / 12 * max(disc.scale) ** 2
