"""The PX4 Newton-Raphson quadrotor controller's step in JAX: the peer flatnr's generated code is timed against.

Written here from the algorithm as issue 16 states it (the controller flown on PX4 hardware):
predict with RK4 (stage 0.1 s, 8 stages over T = 0.8 s) with the input held; dg/du by forward-mode
AD through the integrator (``jax.jacfwd``); ``NR = pinv(dg/du) @ e`` with e the position error and
the yaw error taken the short way round; an integral CBF per input on NR
(``zeta_max = gamma (umax - u) - NR``, ``zeta_min = gamma (umin - u) - NR``, ``v = min(0, zeta_max)``
if ``u >= mid-range`` else ``max(0, zeta_min)``, gamma = 1, thrust in [15, 27] N, rates in +-0.8
rad/s); ``u = u_last + ALPHA (NR + v) dt`` with ALPHA = [50, 60, 60, 60] per input, dt = 0.01.
NED, mass 2 kg, g = 9.8 (bench/models/quadrotor_px4.toml is the same controller as a flatnr model).

Two versions of the same arithmetic: ``step`` fixes the horizon, stage and mass at trace time (8
RK4 stages XLA can see), the leanest JAX we could write; ``step_runtime`` takes them as run-time
arguments, as the public package's step function does (its stage count is then a traced value, so
the integrator is a while loop, traced twice: once for the prediction, once inside ``jacfwd``), and
takes the yaw error through unit quaternions of the two yaw angles, as that package does.  Both
return the same inputs (to rounding).

jax is an optional extra (``pip install flatnr[jax]``); importing this module without it raises
ImportError, which bench/codegen_speed.py reports as a skipped figure.
"""
from __future__ import annotations

import os

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
if os.environ.get("FLATNR_PEER_CPU"):       # before JAX starts its threads, so that they all inherit it
    os.sched_setaffinity(0, {int(os.environ["FLATNR_PEER_CPU"])})

import jax                      # noqa: E402  (after XLA_FLAGS: one CPU thread)
import jax.numpy as jnp         # noqa: E402
import numpy as np              # noqa: E402

jax.config.update("jax_enable_x64", True)

MASS, GRAVITY = 2.0, 9.8
HORIZON, STAGE, DT = 0.8, 0.1, 0.01
ALPHA = jnp.array([50.0, 60.0, 60.0, 60.0])
UMIN, UMAX = jnp.array([15.0, -0.8, -0.8, -0.8]), jnp.array([27.0, 0.8, 0.8, 0.8])
GAMMA = 1.0
#: the issue's case: state (x, y, z, vx, vy, vz, roll, pitch, yaw), last input, reference, the answer
CASE = (np.array([0, 0, -1, 0, 0, 0, 0.01, 0.02, 0.1]), np.array([19.6, 0, 0, 0]), np.array([1, 0, -1.5, 0.2]),
        np.array([21.09435932, -0.0975633, -0.7659186, 0.08264819]))


def dynamics(state, u):
    """NED quadrotor, thrust along -z of the body, ZYX Euler angles, body rates as inputs."""
    _, _, _, vx, vy, vz, roll, pitch, yaw = state
    thrust, p, q, r = u
    sr, cr, sp, cp, sy, cy = jnp.sin(roll), jnp.cos(roll), jnp.sin(pitch), jnp.cos(pitch), jnp.sin(yaw), jnp.cos(yaw)
    k = thrust / MASS
    return jnp.array([vx, vy, vz,
                      -k * (sr * sy + cr * cy * sp), -k * (cr * sy * sp - cy * sr), GRAVITY - k * cr * cp,
                      p + sr * jnp.tan(pitch) * q + cr * jnp.tan(pitch) * r, cr * q - sr * r,
                      sr / cp * q + cr / cp * r])


def predicted_output(state, u):
    """(x, y, z, yaw) at t + T: RK4 with u held."""
    def rk4(_, s):
        k1 = dynamics(s, u)
        k2 = dynamics(s + STAGE / 2 * k1, u)
        k3 = dynamics(s + STAGE / 2 * k2, u)
        k4 = dynamics(s + STAGE * k3, u)
        return s + STAGE / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    s = jax.lax.fori_loop(0, round(HORIZON / STAGE), rk4, state)
    return jnp.array([s[0], s[1], s[2], s[8]])


def _cbf(u, nr):
    zeta_max = GAMMA * (UMAX - u) - nr
    zeta_min = GAMMA * (UMIN - u) - nr
    return jnp.where(u >= (UMIN + UMAX) / 2, jnp.minimum(0.0, zeta_max), jnp.maximum(0.0, zeta_min))


@jax.jit
def step(state, u_last, ref):
    """One controller step: the new input."""
    y = predicted_output(state, u_last)
    e = ref - y
    e = e.at[3].set(jnp.arctan2(jnp.sin(e[3]), jnp.cos(e[3])))        # yaw error the short way round
    G = jax.jacfwd(predicted_output, argnums=1)(state, u_last)
    nr = jnp.linalg.pinv(G) @ e
    return u_last + ALPHA * (nr + _cbf(u_last, nr)) * DT


def _rates_matrix(roll, pitch):
    """Euler-angle rates from body rates (ZYX): the matrix W with (roll', pitch', yaw') = W (p, q, r)."""
    sr, cr, tp, cp = jnp.sin(roll), jnp.cos(roll), jnp.tan(pitch), jnp.cos(pitch)
    return jnp.array([[1.0, sr * tp, cr * tp], [0.0, cr, -sr], [0.0, sr / cp, cr / cp]])


def _dynamics_runtime(state, u, mass):
    """``dynamics`` with the mass as an argument and the attitude kinematics as a matrix product."""
    roll, pitch, yaw = state[6], state[7], state[8]
    sr, cr, sp, cp, sy, cy = jnp.sin(roll), jnp.cos(roll), jnp.sin(pitch), jnp.cos(pitch), jnp.sin(yaw), jnp.cos(yaw)
    k = u[0] / mass
    accel = jnp.array([-k * (sr * sy + cr * cy * sp), -k * (cr * sy * sp - cy * sr), GRAVITY - k * cr * cp])
    return jnp.concatenate([state[3:6], accel, _rates_matrix(roll, pitch) @ u[1:]])


def _output_runtime(state, u, horizon, stage, mass):
    def rk4(_, s):
        k1 = _dynamics_runtime(s, u, mass)
        k2 = _dynamics_runtime(s + stage / 2 * k1, u, mass)
        k3 = _dynamics_runtime(s + stage / 2 * k2, u, mass)
        k4 = _dynamics_runtime(s + stage * k3, u, mass)
        return s + stage / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    s = jax.lax.fori_loop(0, (horizon / stage).astype(int), rk4, state)     # a traced trip count
    return jnp.array([s[0], s[1], s[2], s[8]])


def _unit(q):
    return q / jnp.linalg.norm(q)


def _yaw_quaternion(angle):
    return _unit(jnp.array([jnp.cos(angle / 2), 0.0, 0.0, jnp.sin(angle / 2)]))


def _hamilton(a, b):
    """The quaternion product a b, (w, x, y, z)."""
    return jnp.array([a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
                      a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
                      a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
                      a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]])


def _yaw_error_quaternion(current, desired):
    """desired - current the short way round, from the rotation between the two yaw quaternions."""
    q = _unit(_hamilton(_yaw_quaternion(desired), _yaw_quaternion(current) * jnp.array([1.0, -1, -1, -1])))
    return 2 * jnp.arctan2(q[3], q[0])


@jax.jit
def step_runtime(state, u_last, ref, horizon, stage, dt, mass):
    """``step`` with the horizon, stage, sample time and mass as run-time arguments: (new input, CBF term)."""
    y = _output_runtime(state, u_last, horizon, stage, mass)
    e = (ref - y).at[3].set(_yaw_error_quaternion(y[3], ref[3]))
    G = jax.jacfwd(_output_runtime, argnums=1)(state, u_last, horizon, stage, mass)
    nr = jnp.linalg.pinv(G) @ e
    v = _cbf(u_last, nr)
    return u_last + ALPHA * (nr + v) * dt, v


#: the run-time arguments of ``step_runtime`` (horizon, stage, dt, mass)
RUNTIME = (HORIZON, STAGE, DT, MASS)


def run(state, u_last, ref) -> np.ndarray:
    return np.asarray(step(jnp.asarray(state), jnp.asarray(u_last), jnp.asarray(ref)).block_until_ready())


def run_runtime(state, u_last, ref) -> np.ndarray:
    u, _ = step_runtime(jnp.asarray(state), jnp.asarray(u_last), jnp.asarray(ref), *RUNTIME)
    return np.asarray(u.block_until_ready())


def time_step(points, runtime: bool = False, rounds: int = 30) -> tuple[float, float]:
    """(wall, process CPU) microseconds per step over ``points`` ((state, u_last, ref) tuples), jitted,
    one XLA thread: each the fastest of ``rounds`` rounds over all the points, as the C harness
    times (bench/c/generic_harness.c).  Process CPU time counts JAX's helper threads too, so it can
    exceed the wall time."""
    import time
    extra = RUNTIME if runtime else ()
    fn = step_runtime if runtime else step
    args = [tuple(jnp.asarray(a) for a in p) + extra for p in points]
    jax.block_until_ready(fn(*args[0]))                                # compile
    wall = cpu = float("inf")
    for _ in range(rounds):
        c0, t0 = time.process_time(), time.perf_counter()
        for a in args:
            jax.block_until_ready(fn(*a))
        wall, cpu = min(wall, time.perf_counter() - t0), min(cpu, time.process_time() - c0)
    return 1e6 * wall / len(args), 1e6 * cpu / len(args)


def main() -> None:
    """``python bench/jax_peer.py``: the issue's case and its times; ``--points F.npz`` (arrays X, U, R):
    the times over those points as JSON.  FLATNR_PEER_CPU=k pins the process to CPU k at import
    (bench/codegen_speed.py runs it so, on the CPU it pins the C harness to)."""
    import argparse
    import json
    parser = argparse.ArgumentParser(description=main.__doc__.splitlines()[0])
    parser.add_argument("--points", help="npz file with the states X, last inputs U and references R")
    args = parser.parse_args()
    if args.points:
        data = np.load(args.points)
        points = list(zip(data["X"], data["U"], data["R"]))
        print(json.dumps({label: time_step(points, runtime) for label, runtime in (("static", False),
                                                                                  ("runtime", True))}))
        return
    x, u, r, expect = CASE
    for label, fn, runtime in (("static", run, False), ("run-time arguments", run_runtime, True)):
        got = fn(x, u, r)
        wall, cpu = time_step([CASE[:3]] * 128, runtime)
        print(f"{label}: u = {got}, the issue's {expect}, max difference {np.max(np.abs(got - expect)):.1e}; "
              f"{wall:.1f} us per step wall, {cpu:.1f} us CPU (fastest round, jitted, one XLA thread; "
              "`taskset -c 0` for one CPU)")


if __name__ == "__main__":
    main()
