"""cpgjax.mjx_step against mjx.step: the same numbers bit for bit (the robot walking with contacts,
and a solver that stops early by its tolerance), and no data-dependent while loop left in the
vmapped step (what `robot.Physics(solver_loop="fixed")` is for)."""

import copy

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from conftest import load_benchmark
from cpgjax import batch, mjx_step, robot

STEPS = 40  # learning steps of the robot rollout: 160 physics steps, the lanes settle onto their soles


def _differing(a, b) -> list[str]:
    la, lb = jax.tree_util.tree_flatten_with_path(a)[0], jax.tree.leaves(b)
    return [
        jax.tree_util.keystr(p)
        for (p, x), y in zip(la, lb)
        if not np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
    ]


@pytest.fixture(scope="module")
def lanes():
    mj, model = robot.load_model()
    P, keys = load_benchmark("pipeline_speed").lanes(3)
    return mj, model, P, batch.init_batch(model, P, keys)


def test_robot_steps_equal_bit_for_bit(lanes):
    _, model, P, S = lanes
    a5 = jnp.array([0.0, 0.4, -0.3])  # the lanes also differ in their Table 1 parameters

    def rollout(loop):
        ph = robot.physics(solver_loop=loop)
        step = jax.vmap(lambda p, e, a: robot.step(model, p, e, a, ph))
        return jax.jit(lambda e: jax.lax.scan(lambda e, _: (step(P.env, e, a5), None), e, None, length=STEPS)[0])(S.env)

    fixed, loop = rollout("fixed"), rollout("while")
    assert _differing(fixed, loop) == []
    f_z = np.asarray(fixed.f_z)
    assert np.all(f_z.sum(axis=1) > 1.0), f_z  # standing on the floor: the constraint solver had work
    assert not np.array_equal(np.asarray(fixed.data.qpos[0]), np.asarray(fixed.data.qpos[1]))  # lanes differ


def test_early_exit_by_tolerance_is_kept(lanes):
    """Six iterations with a coarse tolerance: the loop ends by the tolerance before its sixth trip
    (with tolerance 0 the result differs, so an early exit did happen), which the guarded trips
    must reproduce bit for bit."""
    mj, _, _, S = lanes

    def model(tolerance):
        m = copy.deepcopy(mj)
        m.opt.iterations, m.opt.tolerance = 6, tolerance
        return mjx.put_model(m)

    def scan(step):  # the model an argument: both tolerances run one compiled program
        go = jax.vmap(step, in_axes=(None, 0))
        return jax.jit(lambda m, d: jax.lax.scan(lambda d, _: (go(m, d), None), d, None, length=20)[0])

    coarse, fixed_scan = model(1e-3), scan(mjx_step.step)
    fixed = fixed_scan(coarse, S.env.data)
    assert _differing(fixed, scan(mjx.step)(coarse, S.env.data)) == []
    assert _differing(fixed, fixed_scan(model(0.0), S.env.data)) != []
    assert fixed_scan._cache_size() == 1
    # (mjx_step.forward is step's first part: the stepped Data, every field, holds what it computed)


def _primitives(jaxpr) -> set[str]:
    names = set()
    for eqn in jaxpr.eqns:
        names.add(eqn.primitive.name)
        for v in eqn.params.values():
            for sub in v if isinstance(v, (list, tuple)) else (v,):
                if isinstance(sub, jax.extend.core.ClosedJaxpr):
                    names |= _primitives(sub.jaxpr)
                elif isinstance(sub, jax.extend.core.Jaxpr):
                    names |= _primitives(sub)
    return names


def test_no_data_dependent_loop_left(lanes):
    _, model, _, S = lanes
    prims = {
        f: _primitives(jax.make_jaxpr(jax.vmap(f, in_axes=(None, 0)))(model, S.env.data).jaxpr)
        for f in (mjx.step, mjx_step.step)
    }
    assert "while" in prims[mjx.step]  # what the module replaces; if MJX drops it, so can we
    assert "while" not in prims[mjx_step.step] and "cond" not in prims[mjx_step.step]
    assert "scan" in prims[mjx_step.step]


def test_this_mjx_has_what_the_module_needs():
    assert mjx_step.missing() is None  # else robot.step falls back to mjx.step (with a warning): slower on a GPU


def test_refusals(lanes):
    mj, _, _, S = lanes
    m = copy.deepcopy(mj)
    m.opt.integrator = mujoco.mjtIntegrator.mjINT_RK4
    with pytest.raises(ValueError, match="RK4"):
        mjx_step.step(mjx.put_model(m), jax.tree.map(lambda x: x[0], S.env.data))
    with pytest.raises(ValueError, match="solver_loop must be one of"):
        robot.physics(solver_loop="until")


def test_physics_step_is_the_one_robot_step_uses():
    """robot.physics_step, which the benchmarks' bare ceiling steps with, picks by solver_loop."""
    assert robot.physics_step(robot.physics()) is mjx_step.step  # the default: fixed trips
    assert robot.physics_step(robot.physics(solver_loop="while")) is mjx.step
