"""Fuzzy boundary layer of Section 4.3.3: (4-34), Table 4.2, Figs. 4.3 and 4.11 (AFSMC).

Per channel i the thickness ``Phi_i`` of the boundary layer moves by
``Phi_i(k) = Phi_i(k-1) + Delta Phi_i(k-1)``, where ``Delta Phi_i = f_FSMC(|sigma_i|, Psi_hat_i')``
(4-34) is the output of a two-input fuzzy system with the four rules of Table 4.2:

====================  ====================  ==================
                      small ``|Psi_hat'|``  big ``|Psi_hat'|``
====================  ====================  ==================
small ``|sigma|``     0                     ``Delta Phi_PB``
big ``|sigma|``       ``Delta Phi_NB``      ``Delta Phi_NS``
====================  ====================  ==================

The thesis draws its membership functions (Fig. 4.3) and surface (Fig. 4.11) only; what is
chosen here, and why, is in ``docs/theory.md`` ("Chapter 4 controllers", "Fuzzy boundary
layer"). In short:

* **Inputs, normalised.** ``a = |sigma_i| / Phi_i`` (the sliding variable in current layers)
  and ``b = |Psi_hat_i'| / Psi0_i`` (the relative rate of adaptation, 1/s), with ``Psi0_i``
  the nominal ``Psi_i``, so one rule base serves every channel.
* **Memberships.** Two complementary shoulders per input ("small" = 1 up to ``*_small``,
  falling linearly to 0 at ``*_big``; "big" = 1 - "small"), so that every input fires some rule
  with strength >= 1/2.
* **Inference.** Mamdani: AND = min, implication = min (clipping), aggregation = max, centroid
  defuzzification, the defaults of ``skfuzzy.control``. The consequents are triangles of equal
  half-width centred on ``0, Delta Phi_PB, Delta Phi_NB, Delta Phi_NS`` that do not overlap.
  A triangle of half-width ``w`` clipped at ``h`` has area ``w h (2 - h)`` and its centroid at
  its centre, so the centroid of the aggregate is, exactly and in closed form,

  ``Delta Phi = sum_r c_r h_r (2 - h_r) / sum_r h_r (2 - h_r)``

  (``w`` cancels). That is what is coded here, in CasADi, so that it is exported to C with the
  law; scikit-fuzzy computes the same centroid of the piecewise-linear aggregate on a universe
  that contains the triangles' vertices, and ``tests/controllers/test_fuzzy_boundary_layer.py``
  checks the two against each other on a grid of inputs to 1e-9.
* **Consequents** in design layers per second: the increment per control period is
  ``Delta Phi_i(k) = dt Phi0_i f(a, b)``, so the layer evolves the same way at any control
  rate.
* **Bounds.** ``Phi_i`` stays in ``[min_scale, max_scale] Phi0_i`` (``[1, 4] Phi0_i`` by
  default): never thinner than the designed layer, at most four times thicker.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from itertools import combinations
from typing import Any

import casadi as ca
import numpy as np

from models.validation import finite, non_negative, positive

__all__ = ["RULES", "FuzzyBoundaryLayer"]

#: Table 4.2: (``|sigma|`` term, ``|Psi_hat'|`` term) -> consequent, in the order of
#: :meth:`FuzzyBoundaryLayer.rule_strengths`.
RULES: tuple[tuple[str, str, str], ...] = (
    ("small", "small", "zero"),
    ("small", "big", "pb"),
    ("big", "small", "nb"),
    ("big", "big", "ns"),
)

Symbolic = ca.SX | ca.MX | ca.DM


@dataclass(frozen=True)
class FuzzyBoundaryLayer:
    """The fuzzy system ``f_FSMC`` of (4-34) and Table 4.2 on normalised inputs.

    Parameters
    ----------
    sigma_small, sigma_big
        Breakpoints of the ``|sigma_i| / Phi_i`` memberships (``Phi_i`` the current thickness):
        "small" is 1 up to ``sigma_small`` (1: inside the layer) and 0 from ``sigma_big`` (3
        layers away), linear in between; "big" is its complement.
    rate_small, rate_big
        The same for ``|Psi_hat_i'| / Psi0_i`` in 1/s: "small" only at 0 (no adaptation), "big"
        from 0.5 1/s (the estimate moving by half its nominal value per second).
    pb, nb, ns
        Consequent centres ``Delta Phi_PB > 0 > Delta Phi_NS > Delta Phi_NB`` in design layers
        per second (2, -2, -0.5): at full strength PB thickens the layer from ``Phi0`` to
        ``4 Phi0`` in 1.5 s; NB thins it back as fast, NS four times slower.
    min_scale, max_scale
        ``Phi_i`` is kept in ``[min_scale, max_scale] Phi0_i`` (1 and 4).

    Raises
    ------
    ValueError
        If a breakpoint pair is not increasing and non-negative, the consequents are not
        ordered ``nb < ns < 0 < pb``, or the bounds do not satisfy
        ``0 < min_scale <= 1 <= max_scale``.
    """

    sigma_small: float = 1.0
    sigma_big: float = 3.0
    rate_small: float = 0.0
    rate_big: float = 0.5
    pb: float = 2.0
    nb: float = -2.0
    ns: float = -0.5
    min_scale: float = 1.0
    max_scale: float = 4.0

    def __post_init__(self) -> None:
        for low, high in (("sigma_small", "sigma_big"), ("rate_small", "rate_big")):
            lo = non_negative(low, getattr(self, low))
            hi = finite(high, getattr(self, high))
            if hi <= lo:
                raise ValueError(f"{high} ({hi:g}) must be above {low} ({lo:g})")
            object.__setattr__(self, low, lo)
            object.__setattr__(self, high, hi)
        for name in ("pb", "nb", "ns"):
            object.__setattr__(self, name, finite(name, getattr(self, name)))
        if not self.nb < self.ns < 0.0 < self.pb:
            raise ValueError(f"consequents must satisfy nb < ns < 0 < pb, got nb={self.nb:g}, "
                             f"ns={self.ns:g}, pb={self.pb:g}")
        lo, hi = positive("min_scale", self.min_scale), positive("max_scale", self.max_scale)
        if not lo <= 1.0 <= hi:
            raise ValueError(f"min_scale <= 1 <= max_scale required, got {lo:g}, {hi:g}")
        object.__setattr__(self, "min_scale", lo)
        object.__setattr__(self, "max_scale", hi)

    # ----------------------------------------------------------------------------------------
    # the fuzzy system
    # ----------------------------------------------------------------------------------------

    @property
    def centres(self) -> dict[str, float]:
        """Consequent centres by term name (``zero``, ``pb``, ``nb``, ``ns``)."""
        return {"zero": 0.0, "pb": self.pb, "nb": self.nb, "ns": self.ns}

    @property
    def half_width(self) -> float:
        """Half-width of the consequent triangles: half the closest distance between two
        centres, so that they touch but do not overlap (the closed form needs that)."""
        values = sorted(self.centres.values())
        return 0.5 * min(b - a for a, b in combinations(values, 2))

    @staticmethod
    def _small(x: Symbolic, small: float, big: float) -> Symbolic:
        """The "small" shoulder: 1 up to ``small``, 0 from ``big``, linear in between."""
        return ca.fmin(ca.fmax((big - x) / (big - small), 0.0), 1.0)

    def memberships(self, sigma_n: Symbolic, rate_n: Symbolic) -> tuple[Symbolic, ...]:
        """``(small |sigma|, big |sigma|, small rate, big rate)`` for normalised inputs (Fig. 4.3).

        ``sigma_n = |sigma_i| / Phi_i`` and ``rate_n = |Psi_hat_i'| / Psi0_i`` (>= 0).
        """
        s_small = self._small(sigma_n, self.sigma_small, self.sigma_big)
        r_small = self._small(rate_n, self.rate_small, self.rate_big)
        return s_small, 1.0 - s_small, r_small, 1.0 - r_small

    def rule_strengths(self, sigma_n: Symbolic, rate_n: Symbolic) -> list[Symbolic]:
        """Firing strengths of the rules of :data:`RULES` (AND = min)."""
        s_small, s_big, r_small, r_big = self.memberships(sigma_n, rate_n)
        terms = {("small", "small"): (s_small, r_small), ("small", "big"): (s_small, r_big),
                 ("big", "small"): (s_big, r_small), ("big", "big"): (s_big, r_big)}
        return [ca.fmin(*terms[(a, b)]) for a, b, _ in RULES]

    def increment(self, sigma_n: Symbolic, rate_n: Symbolic) -> Symbolic:
        """``f_FSMC`` of (4-34): the layer's rate of change in design layers per second.

        The centroid of the min-clipped, max-aggregated consequent triangles,
        ``sum_r c_r h_r (2 - h_r) / sum_r h_r (2 - h_r)`` (module docstring). The denominator
        is at least 3/4: the complementary memberships fire one rule with ``h >= 1/2``.
        """
        centres = self.centres
        weighted, total = 0.0, 0.0
        for (_, _, term), h in zip(RULES, self.rule_strengths(sigma_n, rate_n), strict=True):
            area = h * (2.0 - h)
            weighted = weighted + centres[term] * area
            total = total + area
        return weighted / total

    def function(self) -> ca.Function:
        """``fuzzy_boundary_layer(sigma_n, rate_n) -> delta_phi``, the CasADi form of
        :meth:`increment` (the surface of Fig. 4.11 in normalised units)."""
        a, b = ca.SX.sym("sigma_n"), ca.SX.sym("rate_n")
        return ca.Function("fuzzy_boundary_layer", [a, b], [self.increment(a, b)],
                           ["sigma_n", "rate_n"], ["delta_phi"])

    def surface(self, layer: float, nominal: float) -> Callable[[float, float], float]:
        """``f(|sigma|, |Psi_hat'|) -> Delta Phi'`` in physical units for one channel.

        For the fuzzy surface of Fig. 4.11: ``layer`` is the channel's ``Phi0`` and ``nominal``
        its ``Psi0``; the returned callable takes ``|sigma|`` (rad/s or m/s) and
        ``|Psi_hat'|`` and returns the layer's rate of change (same unit as sigma, per second)
        while the layer is at its design thickness (:meth:`layer_rate` with ``Phi = Phi0``; a
        thicker layer stretches the ``|sigma|`` axis by ``Phi / Phi0``).
        """
        phi0, psi0 = positive("layer", layer), positive("nominal", nominal)
        fn = self.function()

        def evaluate(abs_sigma: float, abs_rate: float) -> float:
            return phi0 * float(fn(abs(abs_sigma) / phi0, abs(abs_rate) / psi0))

        return evaluate

    # ----------------------------------------------------------------------------------------
    # one control period
    # ----------------------------------------------------------------------------------------

    def layer_rate(self, phi: Symbolic, phi0: Symbolic, abs_sigma: Symbolic,
                   abs_rate: Symbolic, nominal: Symbolic) -> Symbolic:
        """``Delta Phi / dt = Phi0 f(|sigma| / Phi, |Psi_hat'| / Psi0)`` of (4-34), per channel.

        ``|sigma|`` is measured in current layers ``Phi`` (near or inside the layer is "small",
        several layers out "big") and the rate relative to the nominal ``Psi0``; the output is
        in design layers ``Phi0`` per second.
        """
        return phi0 * self.increment(abs_sigma / phi, abs_rate / nominal)

    def next_layer(self, phi: Symbolic, phi0: Symbolic, rate: Symbolic,
                   dt: Symbolic) -> Symbolic:
        """``Phi(k+1) = Phi(k) + Delta Phi(k)`` of Section 4.3.3 with ``Delta Phi = dt rate``
        (:meth:`layer_rate`), clipped to ``[min_scale, max_scale] Phi0``."""
        return ca.fmin(ca.fmax(phi + dt * rate, self.min_scale * phi0), self.max_scale * phi0)

    def output_universe(self, step: float) -> np.ndarray:
        """A sampled output universe on which a sampled-universe Mamdani system (scikit-fuzzy)
        reproduces :meth:`increment`: it spans every consequent triangle and has their vertices
        on its grid.

        Raises
        ------
        ValueError
            If ``step`` does not divide the centres and the half-width (to 1e-9).
        """
        h = positive("step", step)
        w = self.half_width
        points = [*self.centres.values(), w]
        if any(abs(p / h - round(p / h)) > 1e-9 for p in points):
            raise ValueError(f"step {h:g} does not put the triangles' vertices on the grid")
        lo, hi = round((self.nb - w) / h), round((self.pb + w) / h)
        # Rounded so that the vertices are the grid values themselves, not one ulp off.
        return np.round(np.arange(lo, hi + 1) * h, 12)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description."""
        return asdict(self)
