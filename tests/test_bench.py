"""The benchmarks: their error measures and rules on hand-made data (fast), and their quick
modes end to end (slow: they run simulations; `python -m pytest -m slow`)."""
import csv
import math

import numpy as np
import pytest

from torchcrack.bench import accuracy, report, speed


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _num(v):
    return float(v) if v != "" else math.nan


def _outcome(C, n_broken, energy, broken, first_break, M=10):
    return accuracy.Outcome(wall=1.0, status="complete", C=np.asarray(C, float), n_broken=np.asarray(n_broken, float),
                            energy=np.asarray(energy, float), broken=np.asarray(broken, bool), n_triangles=M,
                            n_cells=1, first_break=first_break, solves=len(C), cg_iters=np.zeros(len(C)))


def test_step_l1_and_iou():
    C = np.array([1.0, 2.0])
    # f = 0 before 1, 0.5 on [1, 2), 1 after; g = 0 everywhere: integral over [0, 3] = 0.5 + 1
    assert accuracy.step_l1(C, np.array([0.5, 1.0]), np.zeros(0), np.zeros(0), 3.0) == pytest.approx(1.5)
    # g jumps to 1 at C = 1.5: |f - g| = 0.5 on [1, 1.5), 0.5 on [1.5, 2), 0 after
    assert accuracy.step_l1(C, np.array([0.5, 1.0]), np.array([1.5]), np.array([1.0]), 3.0) == pytest.approx(0.5)
    a, b = np.array([1, 1, 0, 0], bool), np.array([0, 1, 1, 0], bool)
    assert accuracy.iou(a, b) == pytest.approx(1 / 3)
    assert accuracy.iou(np.zeros(3, bool), np.zeros(3, bool)) == 1.0


def test_compare_on_hand_made_outcomes():
    """Every error column against values worked out by hand."""
    ref = _outcome(C=[1.0, 2.0], n_broken=[0, 5], energy=[1.0, 1.0], broken=[1] * 5 + [0] * 5, first_break=1.5)
    # breaks at 1.0 instead of 1.5, 2 triangles more, energy 2 instead of 1 on [1, 2], 3 of its 7 broken shared
    a = _outcome(C=[1.0, 2.0], n_broken=[7, 7], energy=[2.0, 2.0], broken=[0, 0, 1, 1, 1, 1, 1, 1, 1, 0],
                 first_break=1.0)
    err = accuracy.compare(a, ref, C_end=3.0, same_lattice=True)
    assert err["first_break_err"] == pytest.approx(0.5)
    # |f - f_ref| = 0.7 on [1, 2), 0.2 on [2, 3]
    assert err["nbroken_l1"] == pytest.approx(0.7 + 0.2)
    assert err["iou"] == pytest.approx(3 / 9) and err["one_minus_iou"] == pytest.approx(6 / 9)
    # E = 2C vs C on [0, 1], then 2 vs 1: |dE| integrates to 0.5 + 2, E_ref to 0.5 + 2
    assert err["energy_rel_l1"] == pytest.approx(1.0, rel=1e-3)
    assert err["cells_diff"] == 0
    other = accuracy.compare(a, ref, C_end=3.0, same_lattice=False)
    assert math.isnan(other["iou"]) and other["nbroken_l1"] == err["nbroken_l1"]


def test_pareto_front_of_known_points():
    cost = np.array([1.0, 2.0, 3.0, 4.0, 2.0, 5.0, 1.0])
    err = np.array([4.0, 1.0, 2.0, 0.5, 1.0, np.nan, 5.0])
    # 2 is dominated by 1 (cheaper, more accurate); 4 ties with 1 (neither dominates);
    # 5 has no error; 6 is dominated by 0 (same cost, larger error)
    assert accuracy.pareto(cost, err).tolist() == [True, True, False, True, True, False, False]


def test_presets_follow_the_documented_rule():
    def row(case, wall, error, group="knob"):
        return dict(case=case, group=group, status="complete", wall_s=wall, **{accuracy.ERROR_KEY: error})
    rows = [row("reference", 50.0, 0.0, "reference"), row("default", 10.0, 0.30), row("cheap", 5.0, 0.45),
            row("cheaper", 4.0, 0.70), row("same cost", 10.9, 0.25), row("slow", 30.0, 0.10),
            row("too slow", 50.0, 0.01), row("other lattice", 1.0, math.nan)]
    chosen = accuracy.presets(rows)
    assert chosen["default"]["case"] == "same cost"          # most accurate within 1.1x of the default's cost
    assert chosen["fast"]["case"] == "cheap"                 # fastest with error <= 2 x 0.25 (cheaper: 0.70)
    assert chosen["accurate"]["case"] == "slow"              # most accurate within 4 x 10.9 s
    assert accuracy.presets([r for r in rows if r["case"] != "default"]) == {}


@pytest.fixture(scope="module")
def acc(tmp_path_factory):
    out = tmp_path_factory.mktemp("acc")
    return out, accuracy.run(out, quick=True, progress=False)


@pytest.fixture(scope="module")
def spd(tmp_path_factory):
    out = tmp_path_factory.mktemp("speed")
    return out, speed.run(out, quick=True, progress=False)


@pytest.mark.slow
def test_accuracy_files_and_columns(acc):
    out, summary = acc
    for name in ("accuracy.csv", "accuracy.md", "accuracy.png"):
        assert (out / name).stat().st_size > 0
    rows = _rows(out / "accuracy.csv")
    assert list(rows[0]) == accuracy.COLUMNS
    assert summary["cases"] == len(rows)
    assert "## Proposed presets" in (out / "accuracy.md").read_text()
    for r in rows:
        iou = _num(r["iou"])
        assert math.isnan(iou) == r["case"].startswith("n="), r["case"]   # IoU empty across lattices only
    # the written Pareto column is the front of the written rows (cost wall_s, error ERROR_KEY):
    # a front row is dominated by no row, every other row with an error by some row; the
    # reference (error 0 by definition) and rows without an error are never on it
    key = accuracy.ERROR_KEY
    pts = [(r, _num(r["wall_s"]), _num(r[key]) if r["group"] != "reference" else math.nan) for r in rows]
    for r, t, e in pts:
        dominated = any(t2 <= t and e2 <= e and (t2 < t or e2 < e) for _, t2, e2 in pts if math.isfinite(e2))
        assert (r["pareto"] == "True") == (math.isfinite(e) and not dominated), r["case"]
    assert any(r["pareto"] == "True" for r in rows)
    # the written presets (summary and accuracy.md) are those the rule picks from the written rows
    typed = [dict(r, wall_s=_num(r["wall_s"]), **{key: _num(r[key])}) for r in rows]
    chosen = accuracy.presets(typed)
    assert set(chosen) == {"fast", "default", "accurate"}
    assert {k: v for k, v in summary.items() if k.startswith("preset_")} == \
        {f"preset_{k}": v["case"] for k, v in chosen.items()}
    table = (out / "accuracy.md").read_text().split("## Proposed presets")[1]
    for k, v in chosen.items():
        assert f"| {k} | {v['case']} |" in table, k


@pytest.mark.slow
def test_speed_files_and_columns(spd):
    out, summary = spd
    rows = _rows(out / "speed.csv")
    assert list(rows[0]) == speed.COLUMNS
    methods = {r["method"] for r in rows}
    assert {"torchcrack batched", "scipy CG (Jacobi, warm)", "scipy splu (reused)"} <= methods
    assert {r["batch"] for r in rows if r["method"] == "torchcrack batched"} == {str(b) for b in speed.QUICK.batches}
    md = (out / "speed.md").read_text()
    for heading in ("## Per layer and accepted step", "## Shortcuts", "## Memory traffic", "## Targets"):
        assert heading in md
    from torchcrack.linalg import solvers
    if solvers.installed("cholmod"):      # the calm pass against the expert's plain step, with its verdict
        assert "## Calm pass against a plain step" in md and (out / "calm.csv").exists()
        assert "- calm pass, n = 10, B = 1: " in md.split("## Targets")[1]


@pytest.mark.slow
def test_speed_calm_window_needs_no_cg_iterations(spd):
    # before any slip or break U is linear in C: the extrapolated guess already solves the system
    out, _ = spd
    calm = [r for r in _rows(out / "speed.csv") if r["method"].startswith("calm")]
    assert calm and all(_num(r["cg_iters_per_solve"]) <= 1.0 for r in calm)
    assert all(_num(r["breaks_per_step"]) == 0 for r in calm)


def test_dataset_cost_pieces_on_a_small_lattice():
    from torchcrack.bench import dataset_cost
    rows = dataset_cost.pieces(12, 6.0, R=32, repeats=1, snapshots=2)
    assert {r["what"].split(" (")[0] for r in rows} == {"pixel map", "mask", "mask + PNG", "statistics",
                                                         "writer add", "finalize"}
    # every row names the lattice and image it timed (a timing itself is not checked: tests never assert time)
    M = __import__("torchcrack").make_lattice("random", 12, 6.0, 0.5, 0).n_triangles
    assert all((r["n"], r["triangles"], r["resolution"]) == (12, M, 32) and math.isfinite(r["ms"]) for r in rows)
    lat = __import__("torchcrack").make_lattice("random", 24, 10.0, 0.5, 0)
    assert 0.03 < dataset_cost.synthetic_pattern(lat).mean() < 0.3   # a crack network, not empty or full


@pytest.mark.slow
def test_dataset_cost_section_of_bench_speed(spd):
    from torchcrack.bench import dataset_cost
    out, summary = spd
    rows = _rows(out / "dataset.csv")
    assert list(rows[0]) == dataset_cost.COLUMNS and (out / "dataset.md").stat().st_size > 0
    assert {r["what"].split(" (")[0] for r in rows} >= {"pixel map", "mask", "mask + PNG", "statistics",
                                                         "writer add", "finalize"}
    # the rows time the quick scene's lattice at R = 256, and the summary reports the rows' numbers
    sc = dataset_cost.QUICK
    M = __import__("torchcrack").make_lattice("random", sc["n"], sc["L"], 0.5, 0).n_triangles
    assert all((r["n"], r["triangles"], r["resolution"]) == (str(sc["n"]), str(M), "256") for r in rows)
    names = {r["what"].split(" (")[0]: _num(r["ms"]) for r in rows}
    assert len(names) == len(rows)
    for what, ms in names.items():
        assert summary["_".join(what.replace("+", " ").split()) + "_ms"] == pytest.approx(ms, abs=0.006), what
    table = (out / "dataset.md").read_text()
    assert all(f"| {r['what']} | {sc['n']} | {M} | 256 |" in table for r in rows)
    lat = __import__("torchcrack").make_lattice("random", 24, 10.0, 0.5, 0)
    frac = dataset_cost.synthetic_pattern(lat).mean()
    assert 0.03 < frac < 0.3                                   # a crack network, not an empty or a full mask


@pytest.mark.slow      # end to end, long: in .ci/run's slow phase (the default suite stays short)
def test_identity_harness_sees_a_changed_bit_and_nothing_else(tmp_path, capsys):
    """bench/identity.py's comparison: a run's outputs compared with a copy are identical, NaN equals NaN,
    and a one-ulp change of one value, a dtype change and a missing array are each reported by key;
    through its command line, a saved reference checks IDENTICAL, and the same file with one value
    one ulp off checks DIFFER, naming it, with exit status 1 (the npz round trip keeps every dtype)."""
    from torchcrack.bench import identity
    ref = identity.outputs("jacobi")
    path = tmp_path / "ref.npz"
    assert identity.main(["identity.py", "save", str(path), "jacobi"]) == 0
    assert identity.main(["identity.py", "check", str(path), "jacobi"]) == 0
    assert capsys.readouterr().out.splitlines()[-1].startswith("IDENTICAL")
    with np.load(path) as f:
        saved = {k: f[k] for k in f.files}
    assert identity.differences({f"jacobi/{k}": v for k, v in ref.items()}, saved) == []
    u = saved["jacobi/state.u"].copy()
    u.flat[7] = np.nextafter(u.flat[7], np.inf)
    np.savez(path, **dict(saved, **{"jacobi/state.u": u}))
    assert identity.main(["identity.py", "check", str(path), "jacobi"]) == 1
    assert capsys.readouterr().out.startswith("DIFFER: jacobi/state.u (")
    assert identity.differences(ref, {k: np.array(v, copy=True) for k, v in ref.items()}) == []
    assert identity.differences({"x": np.array([np.nan, 1.0])}, {"x": np.array([np.nan, 1.0])}) == []
    new = dict(ref)
    e = ref["series.energy"].copy()
    e[len(e) // 2] = np.nextafter(e[len(e) // 2], np.inf)
    new["series.energy"] = e
    new["state.steps"] = ref["state.steps"].astype(np.int32)
    del new["status"]
    assert identity.differences(ref, new) == ["series.energy", "state.steps", "status"]


@pytest.mark.slow      # end to end, long: in .ci/run's slow phase (the default suite stays short)
def test_whole_run_batch_rows_are_batches_whose_layers_alone_match_them():
    from torchcrack.bench import backends
    rows = backends.batch_runs(quick=True, say=lambda *_: None)
    assert [r["pair"] for r in rows] == list(range(1, backends.BATCH_RUNS_QUICK["pairs"] + 1))
    for r in rows:
        assert r["batch"] > 1              # a batch even where auto would run the layers alone
        assert r["bitwise"], r           # each layer's whole run alone equals its row of the batch
        assert r["cpu_ratio"] > 0 and math.isfinite(r["cpu_ratio"])
    md = "\n".join(backends.markdown([], [], None, report.md_table, batches=rows))
    table = md.split("### Batches over whole runs")[1]
    assert table.count(f"| {rows[0]['n']} | {rows[0]['sites']} |") == len(rows)


def test_fig7_target_line_reads_the_whole_run_of_the_backend_a_run_picks():
    from torchcrack.linalg import solvers
    picked = solvers.resolve("auto")
    whole = [dict(solver=s, wall_s=400.0) for s in solvers.SOLVERS[1:] if s != picked] + \
        [dict(solver=picked, wall_s=61.25)]
    line = speed._fig7_target(whole, quick=False)
    assert f"61.2 s with {picked}" in line and "(met;" in line
    whole[-1]["wall_s"] = 300.0
    assert "NOT met" in speed._fig7_target(whole, quick=False)
    assert "not run without `--whole-run`" in speed._fig7_target(None, quick=False)
    assert "quick mode" in speed._fig7_target(whole, quick=True)


def test_calm_target_lines_name_the_bounded_cases_with_their_verdicts():
    from torchcrack.bench import calm
    rows = [dict(n=10, batch=1, calm_ms=0.6, plain_ms=0.5, ratio=1.2, bound=1.5, met=True,
                 symmetric_ms=0.4, symmetric_ratio=1.5, cholmod_ms=math.nan, cholmod_ratio=math.nan),
            dict(n=10, batch=16, calm_ms=0.05, plain_ms=0.03, ratio=1.7, bound=math.nan, met=None),
            dict(n=40, batch=16, calm_ms=0.3, plain_ms=0.3, ratio=1.0, bound=0.5, met=False),
            dict(n=40, batch=16, calm_ms=0.3, plain_ms=math.nan, ratio=math.nan, bound=0.5, met=None)]
    lines = calm.target_lines(rows)
    assert len(lines) == 3 and "not measured" in lines[2]
    assert "n = 10, B = 1" in lines[0] and "(met: at most 1.5x" in lines[0]
    # the stricter bars where measured (splu in symmetric mode here), none where not (CHOLMOD, NaN)
    assert "splu in symmetric mode, 0.400 ms, 1.50x" in lines[0] and "CHOLMOD" not in lines[0]
    assert "n = 40, B = 16" in lines[1] and "NOT met: at most 0.5x" in lines[1]


def test_calm_vs_plain_times_a_calm_window_against_the_plain_step():
    from torchcrack.linalg import solvers
    from torchcrack.bench import calm
    rows = calm.calm_vs_plain(ns=(10,), batches=(1, 4), reps=1, steps=200, say=lambda *_: None)
    assert [(r["n"], r["batch"]) for r in rows] == [(10, 1), (10, 4)]
    for r in rows:
        assert r["calm_ms"] > 0 and (math.isnan(r["plain_ms"]) or r["plain_ms"] > 0)
        assert math.isnan(r["symmetric_ms"]) or r["symmetric_ms"] > 0
        # CHOLMOD's plain step beside splu's where scikit-sparse imports, NaN where it does not
        if solvers.installed("cholmod"):
            assert math.isnan(r["cholmod_ms"]) or r["cholmod_ms"] > 0
        else:
            assert math.isnan(r["cholmod_ms"]) and math.isnan(r["cholmod_ratio"])
    # a busy machine can time the plain step's difference at <= 0: then no verdict (NaN, "not measured")
    timed = math.isfinite(rows[0]["plain_ms"])
    assert rows[0]["met"] == ((rows[0]["ratio"] <= 1.5) if timed else None) and rows[1]["met"] is None
    md = speed._calm_markdown(rows)
    assert "## Calm pass against a plain step" in md and md.count("| 10 | 120 |") == 2
