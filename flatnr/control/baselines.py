"""Baseline tracking controllers to compare NR laws with, as :class:`flatnr.sim.closed_loop.Controller` objects.

* :class:`NMPCController` (in :mod:`flatnr.control.nmpc`) -- multiple-shooting NMPC by IPOPT;
* :class:`CascadedPID` -- the quadrotor position/attitude cascade of PX4-style flight stacks;
* :class:`FeedbackLinearisation` -- exact input-output linearisation (relative degree 2 per output)
  derived symbolically from the model, with a linear tracking law.

All of them return inputs clipped to the model's bounds.
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np
import sympy

from flatnr.core.casadi_bridge import to_casadi
from flatnr.control.nmpc import NMPCController
from flatnr.core.plant import input_bounds

__all__ = ["CascadedPID", "FeedbackLinearisation", "NMPCController", "reference_derivatives"]

#: finite-difference step for reference derivatives [s]
FD_STEP = 1e-3


def reference_derivatives(t: float, ref_fn, rate_fn=None, step: float = FD_STEP):
    """``(r, r', r'')`` at ``t``: ``r'`` from ``rate_fn`` when given (exact) else a central difference of
    ``ref_fn``; ``r''`` a central difference of ``rate_fn``, else the second difference of ``ref_fn``
    (one call each, three times ``t - step, t, t + step``)."""
    times = np.array([t - step, t, t + step])
    r = np.asarray(ref_fn(times), float).reshape(3, -1)
    if rate_fn is not None:
        rd = np.asarray(rate_fn(times), float).reshape(3, -1)
        return r[1], rd[1], (rd[2] - rd[0]) / (2 * step)
    return r[1], (r[2] - r[0]) / (2 * step), (r[2] - 2 * r[1] + r[0]) / step ** 2


def _wrap(angle):
    return (angle + math.pi) % (2 * math.pi) - math.pi


# ----------------------------------------------------------------------------
# cascaded PID for the quadrotor
# ----------------------------------------------------------------------------
class CascadedPID:
    """Position PID -> desired acceleration -> thrust and attitude -> attitude P -> body rates.

    For the bundled quadrotor (states ``x y z vx vy vz phi theta psi``, ZYX
    Euler angles; inputs collective thrust ``T`` and body rates ``p q r``;
    parameters ``mass``, ``g``), structured like PX4's multicopter position
    and attitude controllers:

    1. position P with velocity feedforward: ``v_sp = K_pos (r - p) + r'``
       (horizontal speed limited to ``v_max``);
    2. velocity PID with acceleration feedforward:
       ``a_sp = K_vel e_v + K_i int e_v + K_d de_v/dt + r''``, ``e_v = v_sp - v``
       (the integral clamped so that ``K_i int e_v`` stays within ``i_max`` m/s^2
       per axis: anti-windup; integral and derivative over the time between updates);
    3. thrust vector ``F = mass (a_sp + g e_z)``, tilted at most ``tilt_max``
       from the vertical; desired roll and pitch put the body z axis along
       ``F`` at the reference yaw: with ``(a1, a2)`` the horizontal part of
       ``F`` in the yaw frame, ``theta_d = atan2(a1, F_z)``,
       ``phi_d = atan2(-a2, hypot(a1, F_z))``; collective thrust
       ``T = F . z_body`` (the projection on the current body axis, as PX4);
    4. attitude P on the Euler errors (roll/pitch ``K_att``, yaw ``K_yaw``,
       the yaw error wrapped to [-pi, pi)) gives Euler rates, mapped to body
       rates by the inverse kinematics ``p = phi' - sin(theta) psi'``,
       ``q = cos(phi) theta' + sin(phi) cos(theta) psi'``,
       ``r = -sin(phi) theta' + cos(phi) cos(theta) psi'``.

    The plant's inputs are body rates, so the rate loop PX4 closes around
    them is taken as ideal.  Gains (defaults, close to PX4's defaults:
    MPC_XY_P 0.95, MPC_XY_VEL_P_ACC 1.8, MPC_XY_VEL_I_ACC 0.4,
    MPC_XY_VEL_D_ACC 0.2, MPC_Z_P 1.0, MPC_Z_VEL_P_ACC 4.0, MPC_Z_VEL_I_ACC 2.0,
    MC_ROLL_P = MC_PITCH_P 6.5, MC_YAW_P 2.8, tilt 45 degrees):
    ``K_pos = (0.95, 0.95, 1.0)`` 1/s, ``K_vel = (1.8, 1.8, 4.0)`` 1/s,
    ``K_i = (0.4, 0.4, 2.0)`` 1/s^2, ``K_d = (0.2, 0.2, 0.0)``, ``K_att = 6.5``
    1/s, ``K_yaw = 2.8`` 1/s.  With the feedforward (``r'``, ``r''`` and the
    yaw rate; PX4 feeds its trajectory setpoints forward the same way) they
    track a circle of radius 1.5 m at 1 m/s to about 4 cm RMS
    (``tests/test_baselines.py``); ``feedforward=False`` leaves the lag
    ``v / K_pos``, about 1 m at 1 m/s.  The reference derivatives come from
    :func:`reference_derivatives`.
    """

    STATES = ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi")
    INPUTS = ("T", "p", "q", "r")

    def __init__(self, model, K_pos=(0.95, 0.95, 1.0), K_vel=(1.8, 1.8, 4.0), K_i=(0.4, 0.4, 2.0),
                 K_d=(0.2, 0.2, 0.0), K_att: float = 6.5, K_yaw: float = 2.8, tilt_max: float = math.radians(45),
                 v_max: float = 5.0, i_max: float = 3.0, feedforward: bool = True, params=None):
        if tuple(model.state_names) != self.STATES or tuple(model.input_names) != self.INPUTS:
            raise ValueError(f"CascadedPID is for the quadrotor model (states {', '.join(self.STATES)}; "
                             f"inputs {', '.join(self.INPUTS)}), not '{model.name}'")
        values = {q.name: q.value for q in model.parameters}
        if params is not None:
            values.update(dict(zip([q.name for q in model.parameters], np.asarray(params, float))))
        self.model = model
        self.mass, self.g = float(values["mass"]), float(values["g"])
        self.K_pos, self.K_vel = np.asarray(K_pos, float), np.asarray(K_vel, float)
        self.K_i, self.K_d = np.asarray(K_i, float), np.asarray(K_d, float)
        self.K_att, self.K_yaw = float(K_att), float(K_yaw)
        self.tilt_max, self.v_max, self.i_max = float(tilt_max), float(v_max), float(i_max)
        self.feedforward = bool(feedforward)
        self.output_names = tuple(o.name for o in model.outputs)
        self.umin, self.umax = (np.array(b, float) for b in input_bounds(model, model.m))
        self.reset(np.zeros(model.n), np.zeros(model.m))

    def reset(self, x0, u0) -> None:
        self._integral = np.zeros(3)
        self._ev_prev = None
        self._t_prev = None

    def update(self, t, x, ref_fn, rate_fn=None) -> np.ndarray:
        r, rd, rdd = reference_derivatives(t, ref_fn, rate_fn)
        pos, vel = x[0:3], x[3:6]
        phi, theta, psi = x[6], x[7], x[8]
        ff = 1.0 if self.feedforward else 0.0
        v_sp = self.K_pos * (r[:3] - pos) + ff * rd[:3]
        vh = math.hypot(v_sp[0], v_sp[1])
        if vh > self.v_max:
            v_sp[:2] *= self.v_max / vh
        ev = v_sp - vel
        step = 0.0 if self._t_prev is None else t - self._t_prev
        dev = (ev - self._ev_prev) / step if step > 0 else np.zeros(3)
        self._ev_prev, self._t_prev = ev, t
        limit = self.i_max / np.maximum(self.K_i, 1e-12)
        self._integral = np.clip(self._integral + ev * step, -limit, limit)
        a_sp = self.K_vel * ev + self.K_i * self._integral + self.K_d * dev + ff * rdd[:3]
        F = self.mass * (a_sp + np.array([0.0, 0.0, self.g]))
        F[2] = max(F[2], 1e-3 * self.mass * self.g)
        fh = math.hypot(F[0], F[1])
        if fh > F[2] * math.tan(self.tilt_max):          # tilt limit: keep the vertical part
            F[:2] *= F[2] * math.tan(self.tilt_max) / fh
        psi_d = r[3]
        c, s = math.cos(psi_d), math.sin(psi_d)
        a1, a2 = c * F[0] + s * F[1], -s * F[0] + c * F[1]
        theta_d = math.atan2(a1, F[2])
        phi_d = math.atan2(-a2, math.hypot(a1, F[2]))
        cph, sph, cth, sth = math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta)
        cps, sps = math.cos(psi), math.sin(psi)
        zb = np.array([cps * sth * cph + sps * sph, sps * sth * cph - cps * sph, cth * cph])
        thrust = float(F @ zb)
        phid = self.K_att * (phi_d - phi)
        thd = self.K_att * (theta_d - theta)
        psid = self.K_yaw * _wrap(psi_d - psi) + ff * rd[3]
        p = phid - sth * psid
        q = cph * thd + sph * cth * psid
        rr = -sph * thd + cph * cth * psid
        return np.clip(np.array([thrust, p, q, rr]), self.umin, self.umax)


# ----------------------------------------------------------------------------
# exact input-output linearisation
# ----------------------------------------------------------------------------
class FeedbackLinearisation:
    """Exact input-output linearisation of a control-affine model whose outputs have relative degree 2.

    With ``x' = f0(x) + G(x) u`` and ``y = h(x)`` (``L_G h = 0``):
    ``y'' = L_f0^2 h + (L_G L_f0 h) u``.  The decoupling matrix
    ``A = L_G L_f0 h`` (m x m), its inverse and ``b = L_f0^2 h`` are derived
    symbolically (sympy Lie derivatives, :attr:`decoupling`, :attr:`decoupling_inverse`),
    and the law is

        u = A^-1 (v - b),   v = r'' + K1 (r' - L_f0 h) + K0 (r - h)

    per output with ``s^2 + K1 s + K0 = (s - p1)(s - p2)`` (``poles``), so
    each tracking error obeys ``e'' + K1 e' + K0 e = 0``.  ``r'`` comes from
    the reference rate when given and ``r''`` by a central difference
    (:func:`reference_derivatives`).  The input is clipped to the model's
    bounds (outside them the linearisation no longer holds).

    Raises ValueError when the model is not affine in the inputs, an output
    has relative degree 1, or ``A`` is singular (the relative degree is not 2
    for every output, e.g. the quadrotor's position through its thrust).
    """

    def __init__(self, model, poles=(-2.0, -2.0), outputs=None, params=None):
        outs = tuple(model.outputs if outputs is None else outputs)
        if len(outs) != model.m:
            raise ValueError(f"feedback linearisation needs as many outputs as inputs ({len(outs)} and {model.m})")
        self.model = model
        self.output_names = tuple(o.name for o in outs)
        m = model.m
        P = np.asarray(poles, float)
        P = np.tile(P, (m, 1)) if P.ndim == 1 else P
        if P.shape != (m, 2) or np.any(P >= 0):
            raise ValueError(f"poles: two negative real poles per output (or one pair for all), got {poles!r}")
        self.poles = P
        self.K1, self.K0 = -(P[:, 0] + P[:, 1]), P[:, 0] * P[:, 1]
        self.params = np.array([q.value for q in model.parameters], float) if params is None \
            else np.asarray(params, float)
        self.umin, self.umax = (np.array(b, float) for b in input_bounds(model, model.m))

        xs, us = sympy.Matrix(model.x), sympy.Matrix(model.u)
        f = model.f
        G = f.jacobian(us)
        if G.free_symbols & set(model.u):
            raise ValueError(f"model '{model.name}' is not affine in its inputs; no input-affine linearisation")
        f0 = f.subs({s: 0 for s in model.u})
        if any(sympy.simplify(e) != 0 for e in f - f0 - G * us):
            raise ValueError(f"model '{model.name}' is not affine in its inputs")
        h = sympy.Matrix([o.expr for o in outs])
        hx = h.jacobian(xs)
        if any(sympy.simplify(e) != 0 for e in hx * G):
            raise ValueError("an output has relative degree 1 (its first derivative depends on the inputs)")
        Lfh = sympy.simplify(hx * f0)
        J = Lfh.jacobian(xs)
        A = sympy.simplify(J * G)
        b = sympy.simplify(J * f0)
        if sympy.simplify(A.det()) == 0:
            raise ValueError("the decoupling matrix L_G L_f h is singular: the outputs do not all have relative "
                             "degree 2")
        self.decoupling = A
        self.decoupling_inverse = sympy.simplify(A.inv())
        self.drift = b
        self.output_rate = Lfh

        x_sx = ca.SX.sym("x", model.n)
        p_sx = ca.SX.sym("p", len(model.parameters)) if model.parameters else ca.SX(0, 1)
        bind = {s: x_sx[i] for i, s in enumerate(model.x)}
        bind.update({s: p_sx[i] for i, s in enumerate(model.p)})
        ref = ca.SX.sym("ref", 3 * m)
        y = ca.vertcat(*to_casadi(list(h), bind))
        yd = ca.vertcat(*to_casadi(list(Lfh), bind))
        # list(M.T) is M column by column, which is how reshape fills a matrix
        Ainv = ca.reshape(ca.vertcat(*to_casadi(list(self.decoupling_inverse.T), bind)), m, m)
        bb = ca.vertcat(*to_casadi(list(b), bind))
        r, rd, rdd = ref[:m], ref[m:2 * m], ref[2 * m:]
        v = rdd + ca.DM(self.K1) * (rd - yd) + ca.DM(self.K0) * (r - y)
        u = Ainv @ (v - bb)
        fn = ca.Function("fbl", [x_sx, p_sx, ref], [u])
        self._fn = fn
        self._x, self._p, self._ref = np.zeros(model.n), self.params.copy(), np.zeros(3 * m)
        self._out = np.zeros(m)
        self._buf, self._eval = fn.buffer()
        for i, a in enumerate((self._x, self._p, self._ref)):
            self._buf.set_arg(i, memoryview(a))
        self._buf.set_res(0, memoryview(self._out))

    def decoupling_identity_residual(self) -> sympy.Matrix:
        """``simplify(A A^-1 - I)``: the zero matrix when the inverse is right (proved symbolically)."""
        m = self.decoupling.shape[0]
        return sympy.simplify(self.decoupling * self.decoupling_inverse - sympy.eye(m))

    def control(self, x, r, rd, rdd) -> np.ndarray:
        """The linearising input (before clipping) for the state and the reference derivatives."""
        m = len(self.output_names)
        self._x[:] = x
        self._ref[:m], self._ref[m:2 * m], self._ref[2 * m:] = r, rd, rdd
        self._eval()
        return self._out.copy()

    def reset(self, x0, u0) -> None:
        pass

    def update(self, t, x, ref_fn, rate_fn=None) -> np.ndarray:
        r, rd, rdd = reference_derivatives(t, ref_fn, rate_fn)
        return np.clip(self.control(x, r, rd, rdd), self.umin, self.umax)
