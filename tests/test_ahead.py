"""Calm steps taken several at a time (torchcrack.ahead) are the loop's steps, bit for bit."""
import math

import numpy as np
import pytest
import torch

import torchcrack as tc
from torchcrack import ahead, cg, slip, stepping
from torchcrack.stepping import MemoryRecorder

H_MAX = ahead.H_MAX     # as shipped (the runs below set it)

# dt_max is twice the default in every scene: half the steps to compare, the same code paths
SCENES = {
    # a batch that mixes mu, tau (0 included) and Cs (inf included), with snapshots to hit
    "mixed": (12, dict(mu=[1.0, 0.5, 1.0, 1.0], tau=[0.01, 0.2, 0.0, 0.05], Cs=[0.3, 0.6, math.inf, 0.8]),
              dict(C_end=1.6, snapshots=(0.4, 1.0, 1.6), dt_max=2e-3)),
    # euler, one tau far below dt_max: that layer relaxes with the exact factor (stepping.auto_exact)
    "tiny_tau": (10, dict(mu=1.0, tau=[1e-6, 0.3], Cs=[0.5, 0.9]), dict(C_end=1.4, dt_max=2e-3)),
    "exact": (10, dict(mu=1.0, tau=[0.002, 0.3], Cs=[0.5, 0.9]), dict(C_end=1.4, integrator="exact", dt_max=2e-3)),
    "float32": (10, dict(mu=1.0, tau=0.01, Cs=0.5), dict(C_end=1.4, dtype="float32", dt_max=2e-3)),
    # ten layers: the calm ones run ahead together, each to its own first step that is not calm
    "wide": (8, dict(mu=1.0, tau=[0.01, 0.1] * 5, Cs=[0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 2.0, math.inf]),
             dict(C_end=1.3, snapshots=(0.9,), dt_max=2e-3)),
    # no layer can slip (the loop then leaves w as it is) and dt grows from a small start
    "sticky": (10, dict(mu=[1.0, 2.0], tau=0.05, Cs=math.inf), dict(C_end=1.3, dt_max=2e-3, dt_growth=1.5)),
}


def _run(name, monkeypatch, h_max):
    n, lay, s = SCENES[name]
    monkeypatch.setattr(ahead, "H_MAX", h_max)
    taken = []
    real = ahead.run_ahead

    def counted(*a, **k):
        got = real(*a, **k)
        taken.append(int(got.taken.sum()))
        return got

    monkeypatch.setattr(ahead, "run_ahead", counted)
    rec = MemoryRecorder()
    r = tc.simulate(tc.make_lattice("random", n, 10.0, 0.5, 0), tc.Layers.of(**lay), tc.Settings(**s), recorder=rec)
    return r, rec, sum(taken)


def _per_member(table):
    order = np.argsort(table["member"], kind="stable")
    return {k: v[order] for k, v in table.items()}


def _equal(a, b):
    """Same dtype, shape and values, NaN where NaN, and for floats the same sign bits (-0.0 is not 0.0)."""
    if a.dtype != b.dtype or a.shape != b.shape:
        return False
    if a.dtype.kind != "f":
        return np.array_equal(a, b)
    return np.array_equal(a, b, equal_nan=True) and np.array_equal(np.signbit(a), np.signbit(b))


@pytest.mark.filterwarnings("ignore::torchcrack.warnings.TorchcrackWarning")
@pytest.mark.parametrize("name", SCENES)
def test_running_ahead_gives_the_loops_run(name, monkeypatch):
    loop, loop_rec, none = _run(name, monkeypatch, 0)
    fast, fast_rec, taken = _run(name, monkeypatch, H_MAX)
    assert none == 0
    steps = int(fast.state.steps.sum())
    assert taken > steps / 4, f"only {taken} of {steps} steps were taken ahead"
    assert stepping._same(loop.state, fast.state)
    assert loop.status == fast.status and loop.solves == fast.solves
    for k, v in loop_rec.series().items():
        assert _equal(v, fast_rec.series()[k]), k
    for k, v in _per_member(loop_rec.removal_table()).items():
        assert _equal(v, _per_member(fast_rec.removal_table())[k]), k
    snaps, fast_snaps = loop_rec.snapshots(), fast_rec.snapshots()
    assert snaps.keys() == fast_snaps.keys()
    for m in snaps:
        for k, v in snaps[m].items():
            assert _equal(np.asarray(v), np.asarray(fast_snaps[m][k])), (m, k)


def test_a_layer_runs_ahead_as_it_would_alone(monkeypatch):
    """Batch invariance holds with the calm steps taken ahead: each layer alone equals its row."""
    n, lay, s = SCENES["mixed"]
    s = dict(s, C_end=1.4, snapshots=(0.4, 1.0, 1.4))      # every layer has cracked by then
    lat = tc.make_lattice("random", n, 10.0, 0.5, 0)
    taken = []
    real = ahead.run_ahead
    monkeypatch.setattr(ahead, "run_ahead", lambda *a, **k: taken.append(real(*a, **k)) or taken[-1])
    both = tc.simulate(lat, tc.Layers.of(**lay), tc.Settings(**s))
    assert sum(int(t.taken.sum()) for t in taken) > int(both.state.steps.sum()) / 4
    assert (both.n_broken > 0).all()
    for b in range(4):
        one = tc.simulate(lat, tc.Layers.of(*(lay[k][b] for k in ("mu", "tau", "Cs"))), tc.Settings(**s))
        assert torch.equal(one.state.u[0], both.state.u[b]) and torch.equal(one.state.e1[0], both.state.e1[b])
        mine = both.series["member"] == b
        assert np.array_equal(one.series["energy"], both.series["energy"][mine])


def test_the_sure_tests_never_say_more_than_the_exact_ones():
    """A column the leap takes as calm is one the loop's exact tests would keep: around the thresholds,
    _surely_kept implies the direct solve's test and _surely_still implies slip.project moves nothing;
    well inside them both say calm."""
    g = torch.Generator().manual_seed(0)
    tol = 1e-6
    near = torch.tensor([1e-13, 1e-11, 1e-10], dtype=torch.float64)          # within the margin of the threshold
    # |r| / (tol |b|) from 0.32 to 3.2, and just around 1
    scale = torch.cat([torch.logspace(-0.5, 0.5, 58, dtype=torch.float64), 1 - near, 1 + near])
    b = torch.randn(400, 64, generator=g, dtype=torch.float64)
    r = torch.randn(400, 64, generator=g, dtype=torch.float64)
    r = r / cg.colnorm(r) * cg.colnorm(b) * tol * scale
    sure = ahead._surely_kept(r, b, tol)
    exact = cg.colnorm(r) <= tol * cg.colnorm(b)
    assert bool((exact | ~sure).all()) and bool(sure[scale < 0.99].all()) and not bool(sure[scale > 1].any())
    # slip: d = U - W of 6 steps x 2 layers, |d| at every site of a column the same, 0.9 to 1.1 of the threshold
    N, h, e = 300, 6, 2
    Cs = torch.tensor([0.4, 0.7], dtype=torch.float64).repeat(h)
    U = torch.randn(h * e, N, 2, generator=g, dtype=torch.float64)
    W = torch.randn(h * e, N, 2, generator=g, dtype=torch.float64)
    d = U - W
    ratio = torch.cat([torch.linspace(0.9, 1.1, 6, dtype=torch.float64), 1 - near, 1 + near])[:, None, None]
    U = W + d / torch.linalg.vector_norm(d, dim=-1, keepdim=True) * Cs[:, None, None] * ratio
    cols = (U - W).reshape(h, e, 2 * N).permute(0, 2, 1)                    # (h, 2N, e)
    sure = ahead._surely_still(cols, Cs)
    moved = slip.project(U, W, Cs, torch.ones(N, dtype=torch.float64))[1].any(-1)
    assert bool((~moved | ~sure).all()) and bool(sure[ratio.flatten() < 0.99].all())
    assert not bool(sure[ratio.flatten() >= 1].any())


def test_the_margin_widens_with_float32_and_the_length_of_a_sum():
    """float32 sums of 3,760 terms differ by order of 1e-4 relative: the band must cover that, and
    the float32 sure test must not call a column kept that the exact float32 test does not."""
    assert ahead.margin(3760, torch.float64) == ahead.MARGIN
    assert ahead.margin(3760, torch.float32) > 1e-4
    g = torch.Generator().manual_seed(1)
    b = torch.randn(3760, 400, generator=g).float()
    r = torch.randn(3760, 400, generator=g).float()
    scale = torch.linspace(0.999, 1.001, 400)
    r = r / cg.colnorm(r) * cg.colnorm(b) * 1e-5 * scale
    sure = ahead._surely_kept(r, b, 1e-5)
    assert bool(((cg.colnorm(r) <= 1e-5 * cg.colnorm(b)) | ~sure).all()) and not bool(sure[scale > 1].any())


def test_horizon_grows_in_calm_and_shrinks_where_a_layer_leaves_it():
    hz = ahead.Horizon()
    assert hz.steps(1, 100) == ahead.H_MIN
    for _ in range(10):
        h = hz.steps(2, 100)
        hz.update(h, torch.tensor([h, h]))
    assert hz.steps(2, 100) == ahead.H_MAX
    hz.update(ahead.H_MAX, torch.tensor([ahead.H_MAX, 3]))
    assert hz.steps(2, 100) == ahead.H_MAX // 2
    # a block of h columns of this width stays within BLOCK_ENTRIES; none runs ahead above MAX_WIDTH
    width = ahead.MAX_WIDTH // 16
    assert 1 <= hz.steps(16, width) and hz.steps(16, width) * 16 * width <= ahead.BLOCK_ENTRIES
    assert hz.steps(16, width + 1) == 0
    # the first h: a block of at most START_ENTRIES entries, within [H_MIN, H_MAX]
    assert ahead.Horizon.start(240).h * 240 <= ahead.START_ENTRIES < 2 * ahead.Horizon.start(240).h * 240
    assert ahead.Horizon.start(10 ** 6).h == ahead.H_MIN and ahead.Horizon.start(1).h == ahead.H_MAX
