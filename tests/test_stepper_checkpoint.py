"""A checkpoint keeps what rebuilds the stepper's factorization: the steps after a
restore are those of the uninterrupted run, to the last bit, without refactorizing at
the checkpoint."""

import numpy as np
import pytest

from pft_fem import Material
from pft_fem.avalanche.frame import FrameController, FrameOptions
from pft_fem.avalanche.initial import initial_state
from pft_fem.avalanche.mesh import structured_mesh
from pft_fem.avalanche.problem import AvalancheProblem
from pft_fem.avalanche.stepper import TimeStepper
from pft_fem.steady import h_stop

M = Material()
SLOPE = 0.633
HS = h_stop(SLOPE, M)


def _stepper(periodic):
    ref = structured_mesh(60.0, 60, 6, "tri", 1, periodic=periodic)
    prob = AvalancheProblem(ref, SLOPE, M, inflow_thickness=None if periodic else HS)
    st = initial_state(prob, None, HS, 6.0, 30.0)
    fc = None if periodic else FrameController(FrameOptions(mode="front", speed=1.0),
                                               ref.x_col, ref.L, HS)
    return TimeStepper(prob, st, "bdf2", frame=fc)


def _advance(ts, t_end):
    for _ in ts.advance(t_end):
        pass


@pytest.mark.parametrize("periodic", [False, True])
def test_restored_stepper_takes_the_uninterrupted_steps(periodic):
    ts = _stepper(periodic)
    _advance(ts, 6.0)
    assert ts.linear.ready  # a factorization is kept across the checkpoint
    data = {k: np.asarray(v) for k, v in ts.checkpoint_data().items()}
    assert "lu_x" in data
    jac = ts.stats["jacobians"]
    _advance(ts, 12.0)
    again = _stepper(periodic)
    again.restore(data)
    assert again.linear.ready and again.stats["jacobians"] == jac
    _advance(again, 12.0)
    assert again.nstep == ts.nstep and again.stats == ts.stats
    for (ta, ra, ha), (tb, rb, hb) in zip(ts.history, again.history, strict=True):
        assert ta == tb and np.array_equal(ra, rb) and np.array_equal(ha, hb)


def test_checkpoint_without_a_kept_factorization():
    ts = _stepper(False)
    _advance(ts, 3.0)
    ts.linear.invalidate()
    data = ts.checkpoint_data()
    assert "lu_x" not in data and "start_trust" in data
    again = _stepper(False)
    again.restore(data)
    assert not again.linear.ready
