"""Crack-tip tracking on synthetic removal sequences with known speeds, and the removal record of a run."""
import numpy as np
import pytest

from torchcrack.paper import crackspeed
from torchcrack import make_lattice, simulate, Layers, Settings
from torchcrack.loop.stepping import MemoryRecorder

A = 0.1   # lattice spacing of the synthetic sequences


def line(origin, direction, v, C0, n, both=False):
    """Removals every spacing A along a ray (both ways if ``both``) at speed v from C0."""
    d = np.asarray(direction, float) / np.hypot(*direction)
    k = np.arange(1, n + 1)
    pts = [np.asarray(origin) + np.outer(k * A, d)]
    Cs = [C0 + k * A / v]
    if both:
        pts.append(np.asarray(origin) - np.outer(k * A, d))
        Cs.append(C0 + k * A / v)
    xy, C = np.concatenate([[origin], *pts]), np.concatenate([[C0], *Cs])
    order = np.argsort(C, kind="stable")
    return xy[order], C[order]


def test_straight_crack_both_ways_gives_its_speed():
    xy, C = line((0, 0), (1, 0.3), v=50.0, C0=1.0, n=40, both=True)
    bs = crackspeed.branches(xy, C, A)
    assert len(bs) == 1 and bs[0].speed == pytest.approx(50.0, rel=1e-6)
    assert bs[0].start_C == 1.0


def test_tip_splitting_keeps_the_front_speed():
    # a crack runs to x = 2, then splits into two tips at +-30 degrees, same speed
    xy1, C1 = line((0, 0), (1, 0), v=20.0, C0=1.0, n=20)
    tip, Ct = xy1[-1], C1[-1]
    xa, Ca = line(tip, (np.cos(0.5), np.sin(0.5)), 20.0, Ct, 20)
    xb, Cb = line(tip, (np.cos(0.5), -np.sin(0.5)), 20.0, Ct, 20)
    xy = np.concatenate([xy1, xa[1:], xb[1:]])
    C = np.concatenate([C1, Ca[1:], Cb[1:]])
    o = np.argsort(C, kind="stable")
    bs = crackspeed.branches(xy[o], C[o], A)
    # one branch; the front is the distance from the start, which grows a little slower
    # than the tips after the split (cos of the half-angle), so the fit lies between
    assert len(bs) == 1
    assert 20.0 * np.cos(0.5) * 0.95 < bs[0].speed <= 20.0 * 1.001


def test_new_crack_from_the_side_of_an_arrested_one_is_its_own_branch():
    xy1, C1 = line((0, 0), (1, 0), v=100.0, C0=1.0, n=30)      # ends at C = 1.03
    xy2, C2 = line((1.5, 0.05), (0, 1), v=10.0, C0=1.2, n=30)  # starts beside it, later, 10x slower
    bs = crackspeed.branches(np.concatenate([xy1, xy2]), np.concatenate([C1, C2]), A)
    assert [round(b.speed, 6) for b in bs] == [100.0, 10.0]
    assert bs[1].first == len(C1)


def test_far_apart_cracks_and_short_spurs():
    xy1, C1 = line((0, 0), (1, 0), v=30.0, C0=1.0, n=30)
    xy2, C2 = line((5, 5), (0, 1), v=60.0, C0=1.0005, n=30)
    spur = np.array([[9.0, 0.0], [9.05, 0.0]])       # two removals: too short to measure
    xy = np.concatenate([xy1, xy2, spur])
    C = np.concatenate([C1, C2, [1.01, 1.011]])
    o = np.argsort(C, kind="stable")
    speeds = sorted(b.speed for b in crackspeed.branches(xy[o], C[o], A))
    assert speeds == pytest.approx([30.0, 60.0], rel=1e-6)
    with pytest.raises(ValueError, match="non-decreasing"):
        crackspeed.branches(xy, C[::-1], A)


def test_fit_power_recovers_an_exponent_and_its_spread():
    rng = np.random.default_rng(1)
    x = np.repeat([0.001, 0.01, 0.05, 0.2], 3)
    y = 3.0 * x ** -0.8 * np.exp(rng.normal(0, 0.1, x.size))
    slope, se, sd = crackspeed.fit_power(x, y, groups=np.tile([0, 1, 2], 4))
    assert slope == pytest.approx(-0.8, abs=3 * se) and 0 < se < 0.1 and 0 < sd < 0.2


def test_run_records_every_removal_in_order():
    lat = make_lattice("random", 16, 8.0, 0.5, 2)
    rec = MemoryRecorder()
    res = simulate(lat, Layers.of(mu=[1.0, 0.1], tau=[0.01, 0.05], Cs=[0.5, 0.5]),
                   Settings(C_end=1.5, snapshots=(1.5,)), recorder=rec)
    table, s = rec.removal_table(), rec.series()
    for b in range(2):
        mine = table["member"] == b
        assert set(table["triangle"][mine]) == set(np.nonzero(rec.snapshots()[b]["broken"][-1])[0])
        assert mine.sum() == res.n_broken[b] == len(set(table["triangle"][mine]))
        assert np.all(np.diff(table["C"][mine]) >= 0) and table["C"][mine][0] == res.first_break_C[b]
        # the C of each removal is the C of an accepted step where n_broken went up
        up = s["C"][(s["member"] == b)][np.diff(np.r_[0, s["n_broken"][s["member"] == b]]) > 0]
        assert np.array_equal(up, table["C"][mine])


@pytest.mark.parametrize("deg", [90.0, 45.0])
def test_junction_angle_of_a_crack_from_the_side_of_another(deg):
    old, C1 = line((0, 0), (1, 0), v=100.0, C0=1.0, n=40)                # arrested at C = 1.04
    t = np.radians(deg)
    new, C2 = line((2.0 + 0.1 * np.cos(t), 0.1 * np.sin(t)), (np.cos(t), np.sin(t)), v=50.0, C0=1.1, n=30)
    ang = crackspeed.junction_angles(np.concatenate([old, new]), np.concatenate([C1, C2]), A)
    assert ang == pytest.approx([deg], abs=1.0)
    # the same geometry without the arrest (the new crack runs straight on): no junction
    assert len(crackspeed.junction_angles(old, C1, A)) == 0


@pytest.mark.slow      # end to end, long: in .ci/run's slow phase (the default suite stays short)
def test_from_run_reads_a_run_directory_as_the_run_in_memory(tmp_path):
    """crackspeed.from_run(run_dir, member) gives the branches of that member's removals in the
    directory, which are those of the same layers simulated in memory (lattice seed per member,
    the removal order and C of each removal), so a run on disk and its API call agree."""
    from torchcrack.run import config, rundir
    cfg = config.from_dict({"lattice": {"n": 12, "L": 8.0}, "model": {"mu": 1.0, "tau": 0.01, "Cs": 0.6},
                            "run": {"C_end": 1.3, "images": False}, "sweep": {"seed": [0, 1]}})
    out = rundir.run(cfg, tmp_path / "r")
    members = cfg.members()
    for m in members:
        lat = make_lattice("random", 12, 8.0, 0.5, m["seed"])
        rec = MemoryRecorder()
        simulate(lat, Layers.of(m["mu"], m["tau"], m["Cs"]), Settings(C_end=1.3), recorder=rec)
        rem = rec.removal_table()
        assert len(rem["triangle"]) > 20                          # the layer cracked
        want = crackspeed.of_removals({"points": lat.points, "triangles": lat.triangles}, rem, 8.0 / 12)
        got = crackspeed.from_run(out, m["member"])
        assert len(got) == len(want) > 0
        assert got == want                                        # frozen dataclasses of floats and ints
