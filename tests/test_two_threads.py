"""The stepper's residual and Jacobian on two threads
(:mod:`pft_fem.avalanche.residual`) are the serial ones to the last bit, so a run takes
the same steps whether or not the machine has a second core."""

import numpy as np
import pytest

from pft_fem import Material
from pft_fem.avalanche.frame import FrameController, FrameOptions
from pft_fem.avalanche.initial import initial_state
from pft_fem.avalanche.mesh import structured_mesh
from pft_fem.avalanche.problem import AvalancheProblem
from pft_fem.avalanche.residual import TwoThreadResidual
from pft_fem.avalanche.stepper import TimeStepper
from pft_fem.steady import h_stop

M = Material()
SLOPE = 0.633
HS = h_stop(SLOPE, M)


def _stepper(periodic, surface="dz"):
    ref = structured_mesh(60.0, 60, 6, "tri", 1, periodic=periodic)
    prob = AvalancheProblem(ref, SLOPE, M, surface_condition=surface,
                            inflow_thickness=None if periodic else HS)
    st = initial_state(prob, None, HS, 6.0, 30.0)
    fc = None if periodic else FrameController(FrameOptions(mode="front", speed=1.0),
                                               ref.x_col, ref.L, HS)
    ts = TimeStepper(prob, st, "bdf2", frame=fc)
    ts.two_threads = TwoThreadResidual(prob)  # also on a one-core machine
    return ts


@pytest.mark.parametrize("periodic, surface", [(False, "dz"), (True, "dn")])
def test_two_threads_give_the_serial_residual_and_jacobian(periodic, surface):
    ts = _stepper(periodic, surface)
    for _ in ts.advance(4.0):
        pass
    ctx, _, _, rho, h = ts._context(0.5)
    ts._ctx = ctx
    x = np.concatenate([rho, h])
    R2, (F2, I2) = ts._evaluate(x)
    J2 = ts._jacobian(x, (F2, I2))
    two = ts.two_threads
    assert two.columns is not None  # the representatives' path was taken
    ts.two_threads = None
    R1, (F1, I1) = ts._evaluate(x)
    J1 = ts._jacobian(x, (F1, I1))
    two.close()
    assert np.array_equal(R1, R2) and np.array_equal(I1, I2)
    for k in ("h", "hx", "hdot", "delta", "vx", "W", "rho_rest"):
        assert np.array_equal(getattr(F1, k), getattr(F2, k)), k
    assert list(F1.extra) == list(F2.extra)
    assert all(np.array_equal(F1.extra[k], F2.extra[k]) for k in F1.extra)
    assert (np.array_equal(J1.indptr, J2.indptr) and np.array_equal(J1.indices, J2.indices)
            and np.array_equal(J1.data, J2.data))


def test_a_run_on_two_threads_takes_the_serial_steps():
    a, b = _stepper(False), _stepper(False)
    b.two_threads = None
    for ts in (a, b):
        for _ in ts.advance(6.0):
            pass
    a.close()
    assert a.nstep == b.nstep and a.stats == b.stats
    for (ta, ra, ha), (tb, rb, hb) in zip(a.history, b.history, strict=True):
        assert ta == tb and np.array_equal(ra, rb) and np.array_equal(ha, hb)


def test_prescribed_fields_stay_serial():
    ref = structured_mesh(60.0, 60, 6, "tri", 1)
    prob = AvalancheProblem(ref, SLOPE, M, velocity_jacobian=True)
    assert not TwoThreadResidual.applies(prob)
