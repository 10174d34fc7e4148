"""The reference base class and the smooth-step helpers every reference shares.

A :class:`Reference` has ``names`` (the tracked outputs, in order), ``value(t)``
and its exact derivative ``rate(t)`` (vectorised over a time array), and a
CasADi path of the same pattern (:meth:`Reference.as_path`). The analytic
references are in :mod:`flatnr.reference.references`, the CSV table in
:mod:`flatnr.reference.table`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import casadi as ca
import numpy as np

__all__ = ["Reference", "as_times", "as_tuple", "as_columns", "NumpyOps", "CasadiOps", "smooth_value", "smoothstep",
           "ramp_time", "format_vector"]


# ----------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------
def format_vector(v) -> str:
    """``(a, b, ...)`` with four significant digits, for descriptions."""
    return "(" + ", ".join(f"{a:.4g}" for a in v) + ")"


def as_times(t) -> np.ndarray:
    return np.atleast_1d(np.asarray(t, dtype=float)).ravel()


def as_tuple(v) -> tuple[float, ...]:
    return tuple(float(a) for a in np.atleast_1d(np.asarray(v, dtype=float)).ravel())


class NumpyOps:
    """The operations a reference pattern uses, on numpy arrays (see :meth:`Reference._pattern`)."""
    sin, cos, exp, fmax = staticmethod(np.sin), staticmethod(np.cos), staticmethod(np.exp), staticmethod(np.maximum)


class CasadiOps:
    """The same operations on CasADi expressions (for :meth:`Reference.as_path`)."""
    sin, cos, exp, fmax = staticmethod(ca.sin), staticmethod(ca.cos), staticmethod(ca.exp), staticmethod(ca.fmax)


def smooth_value(tau, lib):
    """The C-infinity step ``s(tau)`` with ``lib``'s operations (the clamp as in :func:`smoothstep`)."""
    ea, eb = lib.exp(-1.0 / lib.fmax(tau, 1e-3)), lib.exp(-1.0 / lib.fmax(1.0 - tau, 1e-3))
    return ea / (ea + eb)


def as_columns(entries, n: int) -> np.ndarray:
    return np.column_stack([np.broadcast_to(np.asarray(e, dtype=float), (n,)) for e in entries]) if entries \
        else np.zeros((n, 0))


def smoothstep(tau) -> tuple[np.ndarray, np.ndarray]:
    """The C-infinity step ``s(tau)`` (0 for ``tau <= 0``, 1 for ``tau >= 1``) and ``ds/dtau``."""
    tau = np.asarray(tau, dtype=float)
    # below 1e-3, exp(-1/tau) underflows to 0 in double precision anyway: the clamp changes nothing
    a, b = np.maximum(tau, 1e-3), np.maximum(1.0 - tau, 1e-3)
    ea, eb = np.exp(-1.0 / a), np.exp(-1.0 / b)
    s = ea / (ea + eb)
    ds = (ea / a ** 2 * eb + ea * eb / b ** 2) / (ea + eb) ** 2
    return s, ds


def ramp_time(t: np.ndarray, ramp: float) -> tuple[np.ndarray, np.ndarray]:
    """Path time ``s(t)`` and ``ds/dt`` of a start from rest: ``ds/dt`` rises from 0 to 1 over ``ramp`` seconds.

    ``ds/dt = p(t/ramp)`` with the septic smoothstep
    ``p(x) = 35 x^4 - 84 x^5 + 70 x^6 - 20 x^7`` (its first three derivatives
    vanish at both ends), so ``s = ramp (7 x^5 - 14 x^6 + 10 x^7 - 5/2 x^8)``
    on the ramp and ``s = t - ramp/2`` after it; ``s = 0`` before ``t = 0``.
    Without a ramp ``s = t``.
    """
    if ramp <= 0:
        return t, np.ones_like(t)
    x = np.clip(t / ramp, 0.0, 1.0)
    rate = x ** 4 * (35 + x * (-84 + x * (70 - 20 * x)))
    path = ramp * x ** 5 * (7 + x * (-14 + x * (10 - 2.5 * x)))
    after = t > ramp
    return np.where(after, t - ramp / 2, path), np.where(after, 1.0, rate)


@dataclass(frozen=True)
class Reference:
    """Base class: ``base`` (one value per output) everywhere; subclasses move some outputs.

    ``duration`` is the reference's natural length in seconds (None for the
    analytic references, which are defined for all ``t``).
    """

    names: tuple[str, ...]
    base: tuple[float, ...]
    ramp: float = 0.0
    kind: ClassVar[str] = "constant"

    def __post_init__(self) -> None:
        object.__setattr__(self, "names", tuple(str(n) for n in self.names))
        object.__setattr__(self, "base", as_tuple(self.base))
        if len(self.base) != len(self.names):
            raise ValueError(f"{len(self.base)} base values for {len(self.names)} outputs")
        if not all(map(math.isfinite, self.base)):
            raise ValueError(f"the reference's base values must be finite, not {self.base}")
        if not (self.ramp >= 0 and math.isfinite(self.ramp)):
            raise ValueError(f"ramp must be a non-negative number of seconds, not {self.ramp!r}")

    @property
    def m(self) -> int:
        return len(self.names)

    @property
    def duration(self) -> float | None:
        return None

    @property
    def onset(self) -> float:
        """When the reference's abrupt change starts (0; a step's time): transients count from here."""
        return 0.0

    def value(self, t) -> np.ndarray:
        """Reference at the times ``t``: an array ``(len(t), m)``."""
        return self._value(ramp_time(as_times(t), self.ramp)[0])

    def rate(self, t) -> np.ndarray:
        """Exact time derivative of :meth:`value`: an array ``(len(t), m)``."""
        s, ds = ramp_time(as_times(t), self.ramp)
        return self._rate(s) * ds[:, None]

    def as_path(self):
        """The reference as a :class:`flatnr.reference.paths.Path` (CasADi, exact derivatives of every order), built once.

        Its value is :meth:`value` (the same pattern, written once in
        :meth:`_pattern`) and its rate agrees with :meth:`rate`
        (``tests/test_references.py`` checks both); reference shaping needs the
        higher derivatives.
        """
        cached = self.__dict__.get("_as_path")
        if cached is None:
            from flatnr.reference.paths import path, ramp_path_time
            cached = path(self.names, lambda t: self._pattern(ramp_path_time(t, self.ramp), CasadiOps), self.describe())
            self.__dict__["_as_path"] = cached       # a cache, not a field: equality and hashing ignore it
        return cached

    # the pattern as a function of the path time s (s = t without a ramp), one entry per output, with
    # lib's operations: numpy arrays for value(), CasADi expressions for as_path()
    def _pattern(self, s, lib) -> list:
        return list(self.base)

    def _value(self, s: np.ndarray) -> np.ndarray:
        return as_columns(self._pattern(s, NumpyOps), s.size)

    def _rate(self, s: np.ndarray) -> np.ndarray:
        return np.zeros((s.size, self.m))

    def describe(self) -> str:
        return "constant at " + format_vector(self.base)

    def _ramp_text(self) -> str:
        return f", from rest with a {self.ramp:g} s speed ramp" if self.ramp > 0 else ""

    def parameters(self) -> dict:
        """The reference's defining numbers (JSON-friendly)."""
        return {"base": list(self.base), "ramp": self.ramp}
