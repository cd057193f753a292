"""Breaking rules (SPEC §4.4): candidates, the strongest with its lowest-index tie-break,
and the retry dt of a trial with several candidates."""
import math

import pytest
import torch

from torchcrack.model import breaking
from torchcrack.loop import stepping

f64 = torch.float64


def test_candidates_are_live_triangles_at_the_threshold():
    e1 = torch.tensor([[0.5, 0.49, 0.7, 0.9]], dtype=f64)
    alive = torch.tensor([[True, True, True, False]])
    assert breaking.candidates(e1, alive).tolist() == [[True, False, True, False]]


def test_strongest_takes_the_largest_e1_and_the_lowest_index_on_ties():
    e1 = torch.tensor([[0.6, 0.8, 0.7, 0.8, 0.8],      # tie between 1, 3 (4 is no candidate)
                       [0.9, 0.6, 0.6, 0.1, 0.1],      # the largest e1 (0) is no candidate
                       [0.6, 0.6, 0.6, 0.6, 0.6],      # all tied: the first candidate, 1
                       [0.6, 0.6, 0.6, 0.6, 0.6]], dtype=f64)
    cand = torch.tensor([[True, True, True, True, False],
                         [False, True, True, False, False],
                         [False, True, True, True, True],
                         [False] * 5])
    assert breaking.strongest(e1, cand).tolist() == [1, 1, 1, -1]


def _retry(locate, *args):
    """The retry dt as simulate computes it: the rule Settings.choices() looks up for ``locate``."""
    return stepping.Settings(locate=locate).choices().locate(*args)


def _crossing(old, new):
    return (breaking.THRESHOLD - old) / (new - old)


def test_interpolated_retry_lands_between_the_first_two_crossings():
    # three candidates crossing e1 = 1/2 at 0.4, 0.5 and 0.75 of the step, worked by hand;
    # a fourth triangle rising faster is not a candidate (already broken) and must not count
    old = torch.tensor([[0.46, 0.30, 0.20, 0.49]], dtype=f64)
    new = torch.tensor([[0.56, 0.70, 0.60, 0.90]], dtype=f64)
    cand = torch.tensor([[True, True, True, False]])
    assert [_crossing(o, n) for o, n in zip(old[0, :3].tolist(), new[0, :3].tolist())] == \
        pytest.approx([0.4, 0.5, 0.75])
    dt, dt_min = torch.tensor([1e-3], dtype=f64), torch.tensor([1e-6], dtype=f64)
    got = _retry("interpolation", old, new, cand, dt, dt_min)
    assert float(got) == pytest.approx(0.45 * 1e-3, rel=1e-12)      # midway between 0.4 and 0.5
    assert float(_retry("bisection", old, new, cand, dt, dt_min)) == 0.5e-3


def test_interpolated_retry_bounds_and_fallbacks():
    dt, dt_min = torch.tensor([1e-3] * 3, dtype=f64), torch.tensor([1e-6, 1e-6, 4e-4], dtype=f64)
    old = torch.tensor([[0.46, 0.46, 0.0],     # both cross at 0.4: nothing singles one out -> dt/2
                        [0.02, 0.01, 0.0],     # crossings at 0.96, 0.97 of dt -> capped at 0.9 dt
                        [0.49, 0.48, 0.0]],    # crossings at 0.1, 0.2 -> 0.15 dt, raised to dt_min
                       dtype=f64)
    new = torch.tensor([[0.56, 0.56, 0.0], [0.52, 0.515, 0.0], [0.59, 0.58, 0.0]], dtype=f64)
    cand = torch.tensor([[True, True, False]] * 3)
    got = _retry("interpolation", old, new, cand, dt, dt_min)
    assert got.tolist() == pytest.approx([0.5e-3, 0.9e-3, 4e-4], rel=1e-9)
    assert math.isclose(_crossing(0.02, 0.52), 0.96) and abs(_crossing(0.01, 0.515) - 0.97) < 1e-3
