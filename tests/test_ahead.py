"""Calm steps taken several at a time (torchcrack.loop.ahead) are the loop's steps, bit for bit."""
import math

import numpy as np
import pytest
import torch

import torchcrack as tc
from torchcrack.loop import ahead, stepping
from torchcrack.linalg import cg
from torchcrack.model import slip
from torchcrack.model.operator import columns
from torchcrack.loop.settings import Tuning
from torchcrack.loop.stepping import MemoryRecorder

H_MAX = ahead.H_MAX     # as shipped (Tuning.ahead_steps; the runs below set it)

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
    # a low friction threshold: the layer slides on its bottom, its guess kept while every site slips
    # (those steps run ahead, their slip projection in the chain), beside a layer that cracks
    "sliding": (10, dict(mu=1.0, tau=[0.01, 0.02], Cs=[0.1, 0.5]), dict(C_end=1.8, dt_max=2e-3)),
}


def _run(scene, monkeypatch, h_max, slip_width=ahead.SLIP_WIDTH):
    """One run of ``scene`` = (n, layers, settings) with at most h_max steps ahead a call (0: none) and
    slipping steps ahead on lattices up to slip_width: (result, recorder, steps taken ahead, steps taken
    ahead in which some site slipped)."""
    n, lay, s = scene
    taken, slipping = [], []
    real = ahead.run_ahead

    def counted(*a, **k):
        got = real(*a, **k)
        taken.append(int(got.taken.sum()))
        if got.rows is not None:
            slipping.append(int((got.rows["n_slip"] > 0).sum()))
        return got

    monkeypatch.setattr(ahead, "run_ahead", counted)
    rec = MemoryRecorder()
    r = tc.simulate(tc.make_lattice("random", n, 10.0, 0.5, 0), tc.Layers.of(**lay), tc.Settings(**s), recorder=rec,
                    tuning=Tuning(ahead_steps=h_max, ahead_slip_width=slip_width))
    return r, rec, sum(taken), sum(slipping)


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
    loop, loop_rec, none, _ = _run(SCENES[name], monkeypatch, 0)
    fast, fast_rec, taken, slipping = _run(SCENES[name], monkeypatch, H_MAX)
    assert none == 0
    steps = int(fast.state.steps.sum())
    assert taken > steps / 4, f"only {taken} of {steps} steps were taken ahead"
    if name == "sliding":
        assert slipping > 100, f"only {slipping} slipping steps were taken ahead"
        assert (fast.n_broken > 0).any()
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


@pytest.mark.filterwarnings("ignore::torchcrack.warnings.TorchcrackWarning")
@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_slipping_steps_run_ahead_only_without_slip_iters(dtype, monkeypatch):
    """With slip_iters > 0 a slipping step solves again, which the chain does not: those steps stay the
    loop's, and the run is the loop's bit for bit; without, slipping steps do run ahead (also in float32),
    except on a lattice wider than SLIP_WIDTH (set below this one's here)."""
    n, lay, s = SCENES["sliding"]
    s = dict(s, C_end=1.2, dtype=dtype)
    for iters, narrow in ((0, True), (1, True), (0, False)):
        scene = (n, lay, dict(s, slip_iters=iters))
        width = ahead.SLIP_WIDTH if narrow else 100
        loop, loop_rec, _, _ = _run(scene, monkeypatch, 0, width)
        fast, fast_rec, taken, slipping = _run(scene, monkeypatch, H_MAX, width)
        assert taken > 0 and (slipping > 0) == (iters == 0 and narrow)
        assert stepping._same(loop.state, fast.state)
        for k, v in loop_rec.series().items():
            assert _equal(v, fast_rec.series()[k]), k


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


def test_the_sure_test_never_says_more_than_the_exact_one():
    """A column the leap takes as kept is one the loop's exact test would keep: around the threshold
    _surely_kept implies the direct solve's test; well inside it, it says kept."""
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


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_the_chains_slip_projection_is_slip_project_bit_for_bit(dtype):
    """ahead._Projection on the solver's column layout against slip.project on sites: the same new W
    (sign bits included) and the same slipping count per layer, with sites on both sides of the
    threshold and within a few roundings of it, and one layer in which nothing slips."""
    from types import SimpleNamespace
    g = torch.Generator().manual_seed(3)
    N, e = 300, 3
    V = (0.5 + torch.rand(N, generator=g, dtype=torch.float64)).to(dtype)
    Cs = torch.tensor([0.4, 0.7, 5.0], dtype=dtype)
    W = torch.randn(e, N, 2, generator=g, dtype=torch.float64).to(dtype)
    d = torch.randn(e, N, 2, generator=g, dtype=torch.float64).to(dtype)
    near = torch.tensor([1 - 1e-7, 1.0, 1 + 1e-7], dtype=dtype)
    ratio = torch.cat([torch.linspace(0.5, 1.5, N - 3, dtype=dtype), near])[torch.randperm(N, generator=g)]
    U = W + d / torch.linalg.vector_norm(d, dim=-1, keepdim=True) * (Cs[:, None, None].clamp(max=1.0) * ratio[:, None])
    W_ref, slipping = slip.project(U, W, Cs, V)
    op = SimpleNamespace(site_area=V, n_unknowns=2 * N)
    proj = ahead._Projection(SimpleNamespace(op=op, layers=SimpleNamespace(Cs=Cs)), torch.arange(e))
    out, count = np.empty((2 * N, e), dtype=U.numpy().dtype), np.empty(e, dtype=np.int64)
    got = proj(columns(U).numpy(), columns(W).numpy(), out, count)
    assert got is out and count.tolist() == slipping.sum(-1).tolist()
    assert 0 < count[0] < N and count[2] == 0                  # both sides of the threshold; a still layer
    assert _equal(out, columns(W_ref).numpy())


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
    # a call that took nothing: the next chances are let go by, 1, 3, 7, ... of them, up to MAX_WAIT;
    # a call that took a step ends the wait
    hz = ahead.Horizon()
    for wait in (1, 3, 7, 15, 31, 63, 63):
        hz.update(hz.steps(2, 100), torch.tensor([0, 0]))
        assert [hz.steps(2, 100) for _ in range(wait)] == [0] * wait and hz.steps(2, 100) > 0
    hz.update(2, torch.tensor([0, 1]))
    assert hz.wait == 0 and hz.steps(2, 100) > 0
    # the first h: a block of at most START_ENTRIES entries, within [H_MIN, H_MAX]
    assert ahead.Horizon.start(240).h * 240 <= ahead.START_ENTRIES < 2 * ahead.Horizon.start(240).h * 240
    assert ahead.Horizon.start(10 ** 6).h == ahead.H_MIN and ahead.Horizon.start(1).h == ahead.H_MAX
