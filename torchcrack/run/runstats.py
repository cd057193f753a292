"""Pattern statistics of a finished run directory: the library call behind ``torchcrack stats``.

Every snapshot of every member (``snapshots/m*.npz``) gets the statistics of
:func:`torchcrack.statistics.snapshot` on its member's lattice (rebuilt from config.toml,
bit for bit the run's). Written into the run directory:
  stats.csv   member, snapshot, C, mu, tau, Cs, seed and every scalar statistic, one row per snapshot
  stats.png   each statistic of the last snapshot against the first swept parameter (Cs when
              swept; cell areas on a log axis): a cartesian design one line per combination of the
              other swept parameters (legend beside the panels), a random design points coloured by
              the second swept parameter (colour bar)
``run_dir`` may be the run directory or its ``dataset/``.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..base import atomic, paths
from . import config as config_mod
from .reader import read_members, run_dir_of
from ..data import design, statistics

PLOTTED = ("n_cells", "area_mean", "area_cv", "crack_length", "crack_area_fraction", "slipping_fraction",
           "sticky_area", "n_junctions", "T_fraction", "junction_degree", "domokos_n", "domokos_v")


def compute(run_dir: str | Path):
    """Statistics of every snapshot of the run at ``run_dir`` as a pandas DataFrame (stats.csv's rows)."""
    import pandas as pd
    from .chunk import lattice_of
    run = run_dir_of(run_dir)
    cfg = config_mod.load(paths.config(run))
    members = cfg.members()
    status = {}
    if paths.members(run).exists():
        status = {int(r["member"]): r["status"] for r in read_members(run, typed=False)}
    lattices, rows = {}, []
    for m in members:
        path = paths.snapshot(run, m['member'])
        if not path.exists():
            continue
        if m["seed"] not in lattices:
            lattices[m["seed"]] = lattice_of(cfg.lattice, m["seed"])
        lat = lattices[m["seed"]]
        snap = np.load(path)
        for k in range(len(snap["C"])):
            st = statistics.snapshot(lat, snap["broken"][k], snap["slipping"][k],
                                     min_triangles=cfg.dataset.min_triangles)
            st.pop("cell_areas")
            st["T_fraction"] = st["n_T"] / (st["n_T"] + st["n_Y"]) if st["n_T"] + st["n_Y"] else math.nan
            rows.append(dict(member=m["member"], snapshot=k, C=float(snap["C"][k]), mu=m["mu"], tau=m["tau"],
                             Cs=m["Cs"], seed=m["seed"], status=status.get(m["member"], "unknown"), **st))
    return pd.DataFrame(rows)


def write(run_dir: str | Path):
    """Compute the statistics, write stats.csv and stats.png into the run directory; return the
    DataFrame. FileNotFoundError (one line) when the run has no snapshot yet: nothing is written."""
    run = run_dir_of(run_dir)
    df = compute(run)
    if not len(df):
        raise FileNotFoundError(f"{str(run)!r} has no snapshots yet (none reached, or [run] snapshots is "
                                f"empty): no stats.csv written")
    with atomic.replace(run / "stats.csv", "w") as f:
        df.to_csv(f, index=False)
    with atomic.replace(run / "stats.png", "wb") as f:
        plot(df).savefig(f, format="png")
    return df


def final(df):
    """The last snapshot of each member."""
    return df.sort_values("snapshot").groupby("member").tail(1).sort_values("member")


LOG_AXIS = ("area_mean",)        # cell areas span decades between few and many cells


def plot(df):
    """Figure: each statistic of the last snapshot against the first swept parameter."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    last = final(df)
    swept = design.swept(last.to_dict("records")) or ["Cs"]
    x, groups = swept[0], swept[1:]
    grouped = list(last.groupby(groups)) if groups else [((), last)]
    random = bool(groups) and len(grouped) == len(last) > 1     # a random design: every layer its own group
    fig = Figure(figsize=(14.5 if groups else 13, 8.5), dpi=90)
    FigureCanvasAgg(fig)
    handles = []
    for i, name in enumerate(PLOTTED):
        ax = fig.add_subplot(3, 4, i + 1)
        if random:
            c = last[groups[0]]
            from matplotlib.colors import LogNorm, Normalize      # one scale for every panel
            norm = (LogNorm if groups[0] == "tau" and (c > 0).all() else Normalize)(c.min(), c.max())
            handles = [ax.scatter(last[x], last[name], c=c, s=10, cmap="viridis", norm=norm)]
        else:
            for key, g in grouped:
                key = key if isinstance(key, tuple) else (key,)
                g = g.sort_values(x)
                label = ", ".join(f"{k} = {v:.3g}" for k, v in zip(groups, key)) or None
                line, = ax.plot(g[x], g[name], "o-", ms=3, lw=1, label=label)
                if i == 0:
                    handles.append(line)
        if last[name].isna().all():
            ax.text(0.5, 0.5, "NaN in every layer\n(see the dataset card)", ha="center", va="center",
                    fontsize=7, transform=ax.transAxes)
        ax.set_xlabel(x)
        ax.set_title(name, fontsize=9)
        if x in ("tau",):
            ax.set_xscale("log")
        if name in LOG_AXIS and (last[name] > 0).any():
            ax.set_yscale("log")
    fig.suptitle(f"statistics at C = {last['C'].max():.3g} against {x}", fontsize=10)
    fig.tight_layout(rect=(0, 0, 0.88 if groups else 1, 1))
    if random:
        fig.colorbar(handles[0], ax=fig.axes, fraction=0.03, pad=0.02, label=groups[0])
    elif groups:                                 # beside the panels: it hides none
        fig.legend(handles=handles, loc="center right", fontsize=6, title=", ".join(groups), title_fontsize=7)
    return fig


def summary(df) -> str:
    """One line per member: its last snapshot's main statistics."""
    cols = ["member", "mu", "tau", "Cs", "seed", "C", "n_cells", "area_mean", "area_cv", "crack_length",
            "crack_area_fraction", "slipping_fraction", "n_junctions", "n_T", "n_Y", "domokos_n", "domokos_v"]
    if not len(df):
        return "no snapshots"
    return final(df)[cols].to_string(index=False, float_format=lambda v: f"{v:.4g}")
