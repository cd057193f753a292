"""torchcrack.model.masks: numpy's comparisons and mask tests give what torch's formulas give, exactly,
on awkward data (ties, NaN, +-inf, rows without a True entry, float32, broadcasting, strided views)."""
import pytest
import torch

from torchcrack.model import masks, slip


def _data(B, n, dtype, seed):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(B, n, generator=g, dtype=torch.float64).to(dtype)
    x[:, ::7] = 0.5                                   # at the threshold and tied with each other
    x[0, 3], x[0, 4] = float("nan"), float("inf")
    if B > 1:
        x[1, 5] = -float("inf")
        x[-1] = 0.1                                   # a row without one at or above 1/2
    where = torch.rand(B, n, generator=g) > 0.2
    return x, where


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("B", [1, 5])
def test_mask_tests_equal_torch_formulas(dtype, B):
    x, where = _data(B, 301, dtype, seed=B)
    got = masks.at_least(x, 0.5, where)
    assert got.dtype == torch.bool and torch.equal(got, where & (x >= 0.5))
    assert masks.any_(got) is True and masks.any_(torch.zeros(B, 9, dtype=torch.bool)) is False
    # the strongest: the argmax of x masked to -inf, the first index on ties, -1 without a candidate
    ref = torch.argmax(torch.where(got, x, torch.full_like(x, -torch.inf)), dim=-1)
    ref = torch.where(got.any(-1), ref, torch.full_like(ref, -1))
    assert torch.equal(masks.argmax_where(x, got), ref)
    if B > 1:
        assert int(masks.argmax_where(x, got)[-1]) == -1      # the row below the threshold


def test_strongest_ties_and_inf_among_candidates():
    x = torch.tensor([[0.7, 0.9, 0.9, 0.8], [0.6, float("inf"), 0.7, float("inf")], [0.5, 0.5, 0.5, 0.5]],
                     dtype=torch.float64)
    cand = torch.tensor([[True, False, True, True], [True, True, True, True], [False, False, True, True]])
    assert masks.argmax_where(x, cand).tolist() == [2, 1, 2]


def test_at_least_broadcasts_and_reads_strided_views():
    x, where = _data(3, 40, torch.float64, seed=7)
    h = torch.rand(4, 3, 40, dtype=torch.float64)       # a block of steps against one mask, as ahead does
    assert torch.equal(masks.at_least(h, 0.5, where), where & (h >= 0.5))
    xt = x.T.contiguous().T                             # the same values in the transposed layout
    assert torch.equal(masks.at_least(xt, 0.5, where), where & (x >= 0.5))


def test_pair_repeats_each_site_for_both_coordinates():
    x = torch.rand(3, 11, dtype=torch.float64)
    p = slip._pair(x)
    assert p.shape == (3, 11, 2) and p.is_contiguous()
    assert torch.equal(p, x[..., None].expand(3, 11, 2))
    b = x > 0.5
    assert torch.equal(slip._pair(b), b[..., None].expand(3, 11, 2))


def test_slip_projection_is_the_broadcast_formula_bit_for_bit():
    """project's per-coordinate copies of scale and mask change no bit against the broadcast formula."""
    g = torch.Generator().manual_seed(3)
    B, N = 4, 500
    U = (torch.randn(2 * N, B, generator=g, dtype=torch.float64) * 0.5).T.reshape(B, N, 2)   # solver layout
    W = torch.randn(B, N, 2, generator=g, dtype=torch.float64) * 0.5
    V = torch.rand(N, generator=g, dtype=torch.float64) + 0.3
    Cs = torch.tensor([0.3, 0.6, 1.0, float("inf")], dtype=torch.float64)
    kv = (1.0 * V)[None, :, None]
    d = (((U - W) * kv) / kv).contiguous()
    r = torch.linalg.vector_norm(d, dim=-1)
    limit = Cs[:, None]
    sl = r >= limit
    scale = torch.where(sl, limit / r.clamp_min(torch.finfo(r.dtype).tiny), 1.0)
    want = torch.where(sl[..., None], U - d * scale[..., None], W)
    got, slipping = slip.project(U, W, Cs, V)
    assert torch.equal(slipping, sl) and 0 < int(sl.sum()) < B * N
    assert torch.equal(got, want)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_finite_rows_is_the_entrywise_test_on_every_kind_of_row(dtype):
    """A row's sum decides at once only when it is finite; rows with NaN, +-inf, or finite entries whose
    sum overflows (a finite row, which must pass) get the entrywise answer."""
    big = torch.finfo(dtype).max
    x = torch.rand(7, 50, 2, dtype=torch.float64).to(dtype)
    x[1, 3, 0] = float("nan")
    x[2, 49, 1] = float("inf")
    x[3, 0, 0] = -float("inf")
    x[4, :, :] = big                      # finite entries, their sum overflows to inf
    x[5, 0, 0], x[5, 1, 0] = big, -big    # a finite sum of huge finite entries
    x[6, 7, 1], x[6, 8, 1] = float("inf"), -float("inf")   # inf - inf: a NaN sum
    want = torch.isfinite(x).flatten(1).all(-1)
    assert want.tolist() == [True, False, False, False, True, True, False]
    assert torch.equal(masks.finite_rows(x), want)
    xt = x.reshape(7, -1).T.contiguous().T.reshape(7, 50, 2)    # the solver's transposed layout
    assert torch.equal(masks.finite_rows(xt), want)
    assert torch.equal(masks.finite_rows(x[:, :, 0]), torch.isfinite(x[:, :, 0]).all(-1))   # (B, N)
