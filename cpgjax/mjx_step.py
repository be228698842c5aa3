"""MJX's JAX-implementation physics step with the constraint solver's loop at a fixed trip count.

`step(m, d)` and `forward(m, d)` do the arithmetic of `mjx.step` / `mjx.forward` (mujoco-mjx 3.17,
JAX implementation, Euler or implicitfast integrator) with one change of program shape, in the
solver (`solve`):

- MJX runs the Newton (or CG) iterations in a `lax.while_loop` whose exit test is data-dependent:
  the iteration count reached opt.iterations, or the improvement or the gradient fell below
  opt.tolerance. Under vmap the loop runs until every lane's test is false. On a GPU, XLA copies
  such a loop's predicate to the host before every trip, so each physics step of the model's 2
  iterations waits on the host up to 3 times (12 times per 16 ms learning step).
- Here the loop is a `fori_loop` of exactly opt.iterations trips, a count XLA knows, so no
  predicate goes to the host. Each trip applies MJX's own iteration where MJX's own exit test says
  the while loop would still run, and keeps the context unchanged where it would have stopped.
  The while loop never runs again after its first false test, and the test of an unchanged context
  stays false, so a lane gets exactly the while loop's result; under vmap MJX's loop also keeps the
  finished lanes unchanged, by the same select.
- Where MJX's loop would stop after one iteration, this one computes the second and discards it:
  standing lanes under constant controls lose, walking lanes, whose solver uses both iterations on
  nearly every step, gain (the speed on a GPU: reports/performance.md, "Other levers").

It is built on MJX's private solver pieces (`Context`, `_linesearch`, `_update_constraint`,
`_update_gradient`, `_rescale`): tests/test_mjx_step.py checks `step` and `forward` against
mjx.step / mjx.forward bit for bit on lanes with contacts, so a mujoco-mjx release that changes
them fails there first; one that drops them (`missing`) makes robot.step fall back to mjx.step with
a warning. `robot.Physics.solver_loop` chooses between this and mjx.step.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx
from mujoco.mjx._src import forward as _fwd
from mujoco.mjx._src import math as _math
from mujoco.mjx._src import sensor as _sensor
from mujoco.mjx._src import solver as _solver
from mujoco.mjx._src.types import DataJAX, DisableBit, IntegratorType, ModelJAX, SolverType


_NEEDED = ("Context", "_linesearch", "_update_constraint", "_update_gradient", "_rescale")


def missing() -> str | None:
    """What this module needs from mujoco.mjx._src.solver and the installed mujoco-mjx lacks; None
    if nothing (robot.step then steps with mjx.step instead, with a warning)."""
    absent = [n for n in _NEEDED if not hasattr(_solver, n)]
    if not hasattr(_solver.Context, "create"):
        absent.append("Context.create")
    return f"mujoco.mjx._src.solver lacks {', '.join(absent)}" if absent else None


def _check_jax(m: mjx.Model, d: mjx.Data) -> None:
    if not isinstance(m._impl, ModelJAX) or not isinstance(d._impl, DataJAX):
        raise ValueError("cpgjax.mjx_step runs MJX's JAX implementation only: step a Warp model with mjx.step")


def solve(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    """mjx._src.solver.solve (constraint forces by Newton or CG descent, warm-started) with its
    while_loop replaced by opt.iterations guarded trips (module docstring)."""
    _check_jax(m, d)

    def running(ctx: _solver.Context) -> jax.Array:  # solver.solve's loop condition
        improvement = _solver._rescale(m, d, ctx.prev_cost - ctx.cost)
        gradient = _solver._rescale(m, d, _math.norm(ctx.grad))
        done = ctx.solver_niter >= m.opt.iterations
        done |= improvement < m.opt.tolerance
        done |= gradient < m.opt.tolerance
        return ~done

    def iteration(ctx: _solver.Context) -> _solver.Context:  # solver.solve's loop body
        ctx = _solver._linesearch(m, d, ctx)
        prev_grad, prev_mgrad = ctx.grad, ctx.Mgrad
        ctx = _solver._update_constraint(m, d, ctx)
        ctx = _solver._update_gradient(m, d, ctx)
        if m.opt.solver == SolverType.NEWTON:
            search = -ctx.Mgrad
        else:  # Polak-Ribiere
            beta = jnp.dot(ctx.grad, ctx.Mgrad - prev_mgrad)
            beta = beta / jnp.maximum(mujoco.mjMINVAL, jnp.dot(prev_grad, prev_mgrad))
            beta = jnp.maximum(0, beta)
            search = -ctx.Mgrad + beta * ctx.search
        return ctx.replace(search=search, solver_niter=ctx.solver_niter + 1)

    def trip(_, ctx: _solver.Context) -> _solver.Context:
        go = running(ctx)
        new = iteration(ctx)
        return jax.tree.map(lambda a, b: jnp.where(go, a, b), new, ctx)

    qacc = d.qacc_smooth
    if not m.opt.disableflags & DisableBit.WARMSTART:
        warm = _solver.Context.create(m, d.replace(qacc=d.qacc_warmstart), grad=False)
        smth = _solver.Context.create(m, d.replace(qacc=d.qacc_smooth), grad=False)
        qacc = jnp.where(warm.cost < smth.cost, d.qacc_warmstart, d.qacc_smooth)
    d = d.replace(qacc=qacc)

    ctx = _solver.Context.create(m, d)
    if m.opt.iterations == 1:
        ctx = iteration(ctx)
    else:
        ctx = jax.tree.map(jnp.asarray, ctx)  # one carry type for every trip
        ctx = jax.lax.fori_loop(0, m.opt.iterations, trip, ctx)
    return d.tree_replace({"qfrc_constraint": ctx.qfrc_constraint, "qacc": ctx.qacc, "_impl.efc_force": ctx.efc_force})


def forward(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    """mjx.forward (JAX implementation) with `solve` as its constraint solver."""
    _check_jax(m, d)
    d = _fwd.fwd_position(m, d)
    d = _sensor.sensor_pos(m, d)
    d = _fwd.fwd_velocity(m, d)
    d = _sensor.sensor_vel(m, d)
    d = _fwd.fwd_actuation(m, d)
    d = _fwd.fwd_acceleration(m, d)
    if d._impl.efc_J.size == 0:
        return d.replace(qacc=d.qacc_smooth)
    d = solve(m, d)
    return _sensor.sensor_acc(m, d)


def step(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    """mjx.step (JAX implementation): `forward`, then the model's integrator, Euler or
    implicitfast (ValueError for RK4, whose stages would run mjx.forward's while loop)."""
    if m.opt.integrator == IntegratorType.RK4:
        raise ValueError(
            "cpgjax.mjx_step supports the Euler and implicitfast integrators; RK4 "
            "re-enters mjx.forward: use robot.Physics(solver_loop='while')"
        )
    d = forward(m, d)
    if m.opt.integrator == IntegratorType.EULER:
        return _fwd.euler(m, d)
    if m.opt.integrator == IntegratorType.IMPLICITFAST:
        return _fwd.implicit(m, d)
    raise ValueError(f"integrator {m.opt.integrator} is not supported by cpgjax.mjx_step")
