"""Reference trajectories for closed-loop verification, with exact derivatives.

Every reference is a frozen dataclass with ``names`` (the tracked outputs, in
order) and two vectorised methods of a time array ``t`` (shape ``(N,)``):
``value(t)`` and ``rate(t)``, both of shape ``(N, m)``; ``rate`` is the exact
time derivative of ``value`` (the feedforward law needs it).

The builders place the reference relative to the loop's initial point, so the
loop starts on (or next to) it: ``y0 = h(x0)`` and the initial output rate
``y0' = h_x(x0) f(x0, u0)`` (:func:`initial_motion`).  From the first two
entries of ``y0'`` come a heading and a speed; when that speed is below
:data:`SPEED_TOL` (a vehicle at rest, a quadrotor at hover) the speed is
:data:`DEFAULT_SPEED` (1 m/s, output units per second) along output 1, reached
from rest by a smooth speed ramp over :data:`RAMP_TIME` seconds
(:func:`ramp_time`; the pattern then runs in the path time ``s(t)``), so that
a plant at rest is not asked for a velocity jump.

* :func:`circle` -- outputs 1 and 2 on a counter-clockwise circle through
  ``y0``, tangent to the initial heading, travelled at the initial speed, one
  lap per :data:`PERIOD` seconds (radius ``speed * PERIOD / 2 pi``);
* :func:`lemniscate` -- a figure eight (lemniscate of Gerono) through ``y0``,
  leaving it along the initial heading at the initial speed, one figure per
  :data:`PERIOD` seconds;
* :func:`lane_change` -- forward motion at the initial speed along the
  initial heading (output 1 for heading 0) and a smooth lateral shift of
  :data:`LANE_WIDTH` (output 2 for heading 0) over :data:`LANE_DURATION`
  seconds from :data:`LANE_START`;
* :func:`step` -- the initial motion continued (``y0 + y0' t``, a constant for
  a plant at rest) plus :data:`STEP_SIZE` on every output, at
  :data:`STEP_TIME`, smoothed over :data:`STEP_WIDTH` seconds so that the rate
  stays finite and exact;
* :func:`from_csv` -- a table ``t, <one column per output>`` interpolated by
  a cubic spline.

:func:`fitted_reference` sizes an analytic reference from the operating
region: where a tracked output is a state (or input) with declared bounds
(``[assumptions] region``, inputs' min/max), the reference is scaled down
(its speed, radius, shift or step) until its excursion over the run uses at
most :data:`REGION_FILL` of the room between ``y0`` and each bound; outputs
without declared bounds (a position, say) do not limit it.

Every other output stays at ``y0``.  With one tracked output (double
integrator, Van der Pol, cart-pole) ``circle`` and ``lemniscate`` become
sinusoids (``y0 + A sin(w t)`` with ``A w`` the initial rate; the figure
eight's lateral coordinate, at twice the frequency, for ``lemniscate``) and
``lane_change`` is the smooth shift alone.  Smooth transitions use the
C-infinity step ``s(tau) = e(tau) / (e(tau) + e(1 - tau))``,
``e(tau) = exp(-1/tau)`` for ``tau > 0`` (all derivatives vanish at both ends).
"""
from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import casadi as ca
import numpy as np

from flatnr.core.plant import parameter_vector, plant_of
from flatnr.core.errors import FlatnrError
from flatnr.core.region import declared_bounds
from flatnr.reference.table import Tabulated, from_csv
from flatnr.reference.base import Reference, as_times, as_tuple, format_vector, ramp_time, smooth_value, smoothstep

__all__ = ["KINDS", "REGION_FILL", "Circle", "LaneChange", "Lemniscate", "Reference", "Sinusoid", "Step", "Tabulated",
           "circle", "fitted_reference", "from_csv", "initial_motion", "lane_change", "lemniscate", "make_reference",
           "output_bounds", "ramp_time", "region_scale", "smoothstep", "step"]

KINDS = ("circle", "lemniscate", "lane_change", "step")
#: speed used when the initial output rate is (nearly) zero [output units / s]
DEFAULT_SPEED = 1.0
#: an initial output speed below this counts as zero
SPEED_TOL = 1e-6
#: from rest, the speed ramps up smoothly over this time [s]
RAMP_TIME = 2.0
#: one lap of the circle / one figure eight [s]
PERIOD = 20.0
#: lateral shift of the lane change [output units, m] and its timing [s]
LANE_WIDTH, LANE_START, LANE_DURATION = 3.5, 2.0, 4.0
#: size of the step on every output [output units], its time and smoothing width [s]
STEP_SIZE, STEP_TIME, STEP_WIDTH = 1.0, 1.0, 0.2
#: a fitted reference uses at most this share of the room between the initial output and a declared bound
REGION_FILL = 0.5


def _rot(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def _planar(y0dot: Sequence[float]) -> tuple[float, float, float]:
    """(speed, heading, ramp) of outputs 1 and 2: at rest, the default speed along output 1 after a ramp."""
    v = np.asarray(y0dot, float)[:2]
    speed = float(np.hypot(*v))
    if not (speed >= SPEED_TOL and np.isfinite(speed)):
        return DEFAULT_SPEED, 0.0, RAMP_TIME
    return speed, float(math.atan2(v[1], v[0])), 0.0


def _scalar_rate(y0dot: Sequence[float]) -> tuple[float, float]:
    """(rate, ramp) of output 1: at rest, the default speed after a ramp."""
    r = float(np.asarray(y0dot, float)[0])
    return (r, 0.0) if abs(r) >= SPEED_TOL and np.isfinite(r) else (DEFAULT_SPEED, RAMP_TIME)


# ----------------------------------------------------------------------------
# reference types
# ----------------------------------------------------------------------------
def _check_positive(**values) -> None:
    for k, v in values.items():
        if not (v > 0 and math.isfinite(v)):
            raise ValueError(f"{k} must be a positive finite number, not {v!r}")


@dataclass(frozen=True)
class Circle(Reference):
    """Outputs 1, 2: ``center + radius (cos(phase + omega t), sin(phase + omega t))``."""

    center: tuple[float, float] = (0.0, 0.0)
    radius: float = 1.0
    omega: float = 2 * math.pi / PERIOD
    phase: float = 0.0
    kind: ClassVar[str] = "circle"

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "center", as_tuple(self.center))
        _check_positive(radius=self.radius)
        if self.m < 2 or len(self.center) != 2:
            raise ValueError("a circle needs two outputs and a 2-vector centre")

    def _pattern(self, s, lib) -> list:
        out = super()._pattern(s, lib)
        a = self.phase + self.omega * s
        out[0] = self.center[0] + self.radius * lib.cos(a)
        out[1] = self.center[1] + self.radius * lib.sin(a)
        return out

    def _rate(self, t: np.ndarray) -> np.ndarray:
        out = super()._rate(t)
        a = self.phase + self.omega * t
        out[:, 0] = -self.radius * self.omega * np.sin(a)
        out[:, 1] = self.radius * self.omega * np.cos(a)
        return out

    def describe(self) -> str:
        return (f"circle of radius {self.radius:.4g} about {format_vector(self.center)} in ({self.names[0]}, "
                f"{self.names[1]}), period {2 * math.pi / abs(self.omega):.4g} s, speed "
                f"{self.radius * abs(self.omega):.4g}" + self._ramp_text())

    def parameters(self) -> dict:
        return {**super().parameters(), "center": list(self.center), "radius": self.radius,
                "omega": self.omega, "phase": self.phase}


@dataclass(frozen=True)
class Lemniscate(Reference):
    """Outputs 1, 2: ``origin + R(angle) (size sin(w t), size/2 sin(2 w t))`` (lemniscate of Gerono)."""

    origin: tuple[float, float] = (0.0, 0.0)
    size: float = 1.0
    omega: float = 2 * math.pi / PERIOD
    angle: float = 0.0
    kind: ClassVar[str] = "lemniscate"

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "origin", as_tuple(self.origin))
        _check_positive(size=self.size)
        if self.m < 2 or len(self.origin) != 2:
            raise ValueError("a lemniscate needs two outputs and a 2-vector origin")

    def _pattern(self, s, lib) -> list:
        out = super()._pattern(s, lib)
        w = self.omega * s
        a, b = self.size * lib.sin(w), self.size / 2 * lib.sin(2 * w)
        c, sn = math.cos(self.angle), math.sin(self.angle)
        out[0] = self.origin[0] + c * a - sn * b
        out[1] = self.origin[1] + sn * a + c * b
        return out

    def _rate(self, t: np.ndarray) -> np.ndarray:
        out = super()._rate(t)
        w = self.omega * t
        local = self.size * self.omega * np.stack([np.cos(w), np.cos(2 * w)])
        out[:, :2] = (_rot(self.angle) @ local).T
        return out

    def describe(self) -> str:
        return (f"figure eight of half-width {self.size:.4g} from {format_vector(self.origin)} in ({self.names[0]}, "
                f"{self.names[1]}), period {2 * math.pi / abs(self.omega):.4g} s, "
                f"speed at the centre {self.size * abs(self.omega) * math.sqrt(2):.4g}" + self._ramp_text())

    def parameters(self) -> dict:
        return {**super().parameters(), "origin": list(self.origin), "size": self.size,
                "omega": self.omega, "angle": self.angle}


@dataclass(frozen=True)
class Sinusoid(Reference):
    """Output 1: ``base + amplitude sin(omega t)`` (``amplitude`` may be negative)."""

    amplitude: float = 1.0
    omega: float = 2 * math.pi / PERIOD
    kind: ClassVar[str] = "sinusoid"

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_positive(omega=self.omega)
        if not math.isfinite(self.amplitude):
            raise ValueError(f"amplitude must be finite, not {self.amplitude!r}")

    def _pattern(self, s, lib) -> list:
        out = super()._pattern(s, lib)
        out[0] = out[0] + self.amplitude * lib.sin(self.omega * s)
        return out

    def _rate(self, t: np.ndarray) -> np.ndarray:
        out = super()._rate(t)
        out[:, 0] = self.amplitude * self.omega * np.cos(self.omega * t)
        return out

    def describe(self) -> str:
        return (f"sinusoid on {self.names[0]}: {self.base[0]:.4g} + {self.amplitude:.4g} sin({self.omega:.4g} t), "
                f"period {2 * math.pi / self.omega:.4g} s" + self._ramp_text())

    def parameters(self) -> dict:
        return {**super().parameters(), "amplitude": self.amplitude, "omega": self.omega}


@dataclass(frozen=True)
class LaneChange(Reference):
    """Forward at ``speed`` along ``heading`` and a smooth lateral ``shift`` (to the left).

    With two or more outputs, outputs 1, 2 are
    ``base + speed t d + shift s((t - start)/length) n`` with
    ``d = (cos heading, sin heading)`` and ``n = (-sin heading, cos heading)``;
    with one output, ``base + shift s((t - start)/length)``.
    """

    speed: float = DEFAULT_SPEED
    heading: float = 0.0
    shift: float = LANE_WIDTH
    start: float = LANE_START
    length: float = LANE_DURATION
    kind: ClassVar[str] = "lane_change"

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_positive(length=self.length)
        if not all(map(math.isfinite, (self.speed, self.heading, self.shift, self.start))):
            raise ValueError("lane change parameters must be finite")

    def _frame(self) -> tuple[np.ndarray, np.ndarray]:
        c, s = math.cos(self.heading), math.sin(self.heading)
        return np.array([c, s]), np.array([-s, c])

    def _pattern(self, s, lib) -> list:
        out = super()._pattern(s, lib)
        lateral = self.shift * smooth_value((s - self.start) / self.length, lib)
        if self.m == 1:
            out[0] = out[0] + lateral
            return out
        d, n = self._frame()
        for i in (0, 1):
            out[i] = out[i] + self.speed * s * d[i] + lateral * n[i]
        return out

    def _rate(self, t: np.ndarray) -> np.ndarray:
        out = super()._rate(t)
        _, ds = smoothstep((t - self.start) / self.length)
        if self.m == 1:
            out[:, 0] = self.shift * ds / self.length
            return out
        d, n = self._frame()
        out[:, :2] = self.speed * d[None, :] + np.outer(self.shift * ds / self.length, n)
        return out

    def describe(self) -> str:
        if self.m == 1:
            return (f"smooth shift of {self.names[0]} by {self.shift:.4g} over "
                    f"[{self.start:g}, {self.start + self.length:g}] s")
        return (f"lane change: forward at {self.speed:.4g} along heading {self.heading:.4g} rad in "
                f"({self.names[0]}, {self.names[1]}), lateral shift {self.shift:.4g} over path time "
                f"[{self.start:g}, {self.start + self.length:g}] s" + self._ramp_text())

    def parameters(self) -> dict:
        return {**super().parameters(), "speed": self.speed, "heading": self.heading, "shift": self.shift,
                "start": self.start, "length": self.length}


@dataclass(frozen=True)
class Step(Reference):
    """``base + velocity t + size s((t - time)/width)`` on every output (a smoothed step).

    ``s`` is the C-infinity step: the reference reaches ``base + size`` (plus
    the motion) at ``time + width`` and its rate is finite and exact.
    """

    size: tuple[float, ...] = ()
    velocity: tuple[float, ...] = ()
    time: float = STEP_TIME
    width: float = STEP_WIDTH
    kind: ClassVar[str] = "step"

    def __post_init__(self) -> None:
        super().__post_init__()
        size = as_tuple(self.size) if len(self.size) else (STEP_SIZE,) * self.m
        vel = as_tuple(self.velocity) if len(self.velocity) else (0.0,) * self.m
        if len(size) != self.m or len(vel) != self.m:
            raise ValueError("step size and velocity need one value per output")
        object.__setattr__(self, "size", size)
        object.__setattr__(self, "velocity", vel)
        _check_positive(width=self.width)
        if self.ramp:
            raise ValueError("a step reference has no speed ramp (ramp must be 0)")

    @property
    def onset(self) -> float:
        return self.time

    def _pattern(self, s, lib) -> list:       # no ramp: s = t
        jump = smooth_value((s - self.time) / self.width, lib)
        return [b + v * s + h * jump for b, v, h in zip(self.base, self.velocity, self.size)]

    def rate(self, t) -> np.ndarray:
        t = as_times(t)
        _, ds = smoothstep((t - self.time) / self.width)
        return np.tile(np.asarray(self.velocity), (t.size, 1)) + np.outer(ds / self.width, self.size)

    def describe(self) -> str:
        moving = any(self.velocity)
        return (f"step of {format_vector(self.size)} at t = {self.time:g} s (smoothed over {self.width:g} s)"
                + (f" on top of the initial motion {format_vector(self.velocity)} per second" if moving else ""))

    def parameters(self) -> dict:
        return {**super().parameters(), "size": list(self.size), "velocity": list(self.velocity),
                "time": self.time, "width": self.width}


# ----------------------------------------------------------------------------
# builders
# ----------------------------------------------------------------------------
def circle(names: Sequence[str], y0, y0dot, period: float = PERIOD, scale: float = 1.0) -> Reference:
    """A circle through ``y0`` tangent to the initial motion (a sinusoid for one output); ``scale``
    multiplies the speed (and so the radius)."""
    names, y0 = tuple(names), np.asarray(y0, float)
    w = 2 * math.pi / period
    if len(names) == 1:
        rate, ramp = _scalar_rate(y0dot)
        return Sinusoid(names, y0, ramp, amplitude=scale * rate / w, omega=w)
    speed, heading, ramp = _planar(y0dot)
    radius = scale * speed / w
    normal = np.array([-math.sin(heading), math.cos(heading)])
    center = y0[:2] + radius * normal
    return Circle(names, y0, ramp, center=center, radius=radius, omega=w, phase=heading - math.pi / 2)


def lemniscate(names: Sequence[str], y0, y0dot, period: float = PERIOD, scale: float = 1.0) -> Reference:
    """A figure eight through ``y0`` leaving along the initial motion (a sinusoid for one output);
    ``scale`` multiplies the speed (and so the size)."""
    names, y0 = tuple(names), np.asarray(y0, float)
    w = 2 * math.pi / period
    if len(names) == 1:
        # the figure eight's lateral coordinate: twice the frequency, initial rate as measured
        rate, ramp = _scalar_rate(y0dot)
        return Sinusoid(names, y0, ramp, amplitude=scale * rate / (2 * w), omega=2 * w)
    speed, heading, ramp = _planar(y0dot)
    # the local curve leaves the origin at 45 degrees with speed size * w * sqrt(2)
    return Lemniscate(names, y0, ramp, origin=y0[:2], size=scale * speed / (w * math.sqrt(2)), omega=w,
                      angle=heading - math.pi / 4)


def lane_change(names: Sequence[str], y0, y0dot, scale: float = 1.0) -> Reference:
    """Forward at the initial speed along the initial heading, shifted :data:`LANE_WIDTH` to the left;
    ``scale`` multiplies the speed and the shift."""
    names = tuple(names)
    if len(names) == 1:
        return LaneChange(names, y0, speed=0.0, shift=scale * LANE_WIDTH)
    speed, heading, ramp = _planar(y0dot)
    return LaneChange(names, y0, ramp, speed=scale * speed, heading=heading, shift=scale * LANE_WIDTH)


def step(names: Sequence[str], y0, y0dot, scale: float = 1.0) -> Reference:
    """``y0 + y0' t`` plus :data:`STEP_SIZE` (times ``scale``) on every output at :data:`STEP_TIME` (smoothed)."""
    names = tuple(names)
    vel = np.where(np.abs(np.asarray(y0dot, float)) >= SPEED_TOL, y0dot, 0.0)
    return Step(names, y0, size=(scale * STEP_SIZE,) * len(names), velocity=vel)


BUILDERS = {"circle": circle, "lemniscate": lemniscate, "lane_change": lane_change, "step": step}


def initial_motion(model, names: Sequence[str], x0, u0, params=None) -> tuple[np.ndarray, np.ndarray]:
    """``(y0, y0')``: the outputs ``h(x0)`` and their rate ``h_x(x0) f(x0, u0)`` (CasADi)."""
    by_name = {o.name: o for o in model.flat_outputs + model.outputs}
    unknown = [n for n in names if n not in by_name]
    if unknown:
        raise ValueError(f"model '{model.name}' has no output named {', '.join(unknown)}")
    x, u, p, f, h = plant_of(model).graphs([by_name[n] for n in names])
    fun = ca.Function("motion", [x, u, p], [h, ca.jtimes(h, x, f)])
    pv = parameter_vector(model) if params is None else np.asarray(params, float)
    y0, rate = fun(np.asarray(x0, float), np.asarray(u0, float), pv)
    return np.array(y0, float).ravel(), np.array(rate, float).ravel()


def output_bounds(model, names: Sequence[str]) -> list[tuple[float | None, float | None] | None]:
    """Per tracked output: the declared bounds ``(lo, hi)`` of the state or input it is (None: it is an
    expression, or nothing bounds it; :func:`flatnr.core.region.declared_bounds`)."""
    bounds = declared_bounds(model)
    by_name = {o.name: o for o in model.flat_outputs + model.outputs}
    out = []
    for name in names:
        expr = by_name[name].expr
        b = bounds.get(expr) if getattr(expr, "is_Symbol", False) else None
        out.append(b if b is not None and (b[0] is not None or b[1] is not None) else None)
    return out


def region_scale(ref: Reference, y0, bounds, duration: float, horizon: float = 0.0) -> float:
    """The largest ``s <= 1`` such that ``s`` times the excursion of ``ref`` over ``[0, duration + horizon]``
    uses at most :data:`REGION_FILL` of the room between ``y0`` and each declared bound."""
    t = np.linspace(0.0, float(duration) + float(horizon), 4001)
    v = ref.value(t)
    y0 = np.asarray(y0, float)
    scale = 1.0
    for i, b in enumerate(bounds):
        if b is None or i >= v.shape[1]:
            continue
        lo, hi = b
        up, down = float(np.max(v[:, i]) - y0[i]), float(y0[i] - np.min(v[:, i]))
        for room, reach in ((None if hi is None else hi - y0[i], up), (None if lo is None else y0[i] - lo, down)):
            if room is not None and room > 0 and reach > 0 and np.isfinite(reach):
                scale = min(scale, REGION_FILL * room / reach)
    return float(scale)


def fitted_reference(kind: str, model, law, x0, u0, duration: float, horizon: float = 0.0) -> tuple[Reference, float]:
    """``(reference, scale)``: the analytic reference ``kind`` of :func:`make_reference`, scaled down by
    ``scale <= 1`` where it would leave the declared bounds of a tracked output (:func:`region_scale`)."""
    if kind not in BUILDERS:
        raise FlatnrError(f"unknown reference {kind!r}; choose one of {', '.join(KINDS)}")
    names = tuple(law.output_names)
    y0, rate = _initial(model, names, x0, u0, law)
    ref = BUILDERS[kind](names, y0, rate)
    scale = region_scale(ref, y0, output_bounds(model, names), duration, horizon)
    if scale < 1.0:
        ref = BUILDERS[kind](names, y0, rate, scale=scale)
    return ref, scale


def _initial(model, names, x0, u0, law):
    y0, rate = initial_motion(model, names, x0, u0, law.defaults.get("p"))
    if not (np.all(np.isfinite(y0)) and np.all(np.isfinite(rate))):
        raise FlatnrError(f"model '{model.name}': the outputs or their rate are not finite at the initial point")
    return y0, rate


def make_reference(kind_or_csv_path, model, law, x0, u0) -> Reference:
    """The reference ``kind_or_csv_path`` names (one of :data:`KINDS` or a ``.csv`` file) for ``law``'s outputs.

    Analytic references start at the initial output ``h(x0)`` and follow the
    initial motion (see the module docstring); a CSV file is used as it is.
    """
    spec = os.fspath(kind_or_csv_path)
    names = tuple(law.output_names)
    if spec in BUILDERS:
        y0, rate = _initial(model, names, x0, u0, law)
        return BUILDERS[spec](names, y0, rate)
    if spec.lower().endswith(".csv") or os.path.isfile(spec):
        return from_csv(spec, names)
    raise FlatnrError(f"unknown reference {spec!r}; choose one of {', '.join(KINDS)} "
                      f"or a CSV file with the columns t, {', '.join(names)}")
