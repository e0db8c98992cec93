"""granstoch.engine.core: the spatial order of the engine's particles."""
import numpy as np
import pytest

from granstoch._core._engine import cell_order
from granstoch.engine.core import spatial_order


def _argsort_reference(pos, box, nc):
    """The serpentine cell key by numpy (floor, Python modulo), stably argsorted."""
    c = np.floor(pos / box * nc).astype(np.int64) % nc
    cx = np.where(c[:, 1] % 2 == 0, c[:, 0], nc - 1 - c[:, 0])
    return np.argsort(c[:, 1] * nc + cx, kind="stable")


@pytest.mark.parametrize("spread", [1.0, 3.0])
def test_cell_order_is_the_stable_argsort_of_the_serpentine_key(spread):
    """Inside the box and, with spread 3, far outside it on both sides (unwrapped
    positions): the compiled counting sort gives numpy's permutation."""
    rng = np.random.default_rng(11)
    box, nc = 17.3, 8
    pos = rng.uniform(-(spread - 1) * box, spread * box, (3000, 2))
    pos[:5] = [[0.0, 0.0], [box, box], [-box, 2 * box], [box / nc, 0.0], [-1e-300, 0.0]]
    perm = cell_order(np.ascontiguousarray(pos), box, nc)
    assert np.array_equal(perm, _argsort_reference(pos, box, nc))
    assert np.array_equal(spatial_order(pos, box, cell=box / nc), perm)
    assert np.array_equal(np.sort(perm), np.arange(len(pos)))
