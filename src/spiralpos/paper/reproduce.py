"""Tables 2, 4 and 5 of the paper, recomputed, with the paper's values beside ours.

Each ``table*`` function returns one JSON-ready dict: ``{"table": ..., "units": ...,
"protocol": {...}, "rows": [...]}``; every row holds ``d``, our mean errors ``o1``, ``o2``,
``o3``, the paper's ``paper_o1``, ``paper_o2``, ``paper_o3`` (None where the paper gives
none), ``failures`` per method, and medians, standard deviations and mean execution times.
Failures never enter a mean.  :func:`format_table` renders such a dict as text.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict

from .data import MM_PER_UNIT, TABLE2, TABLE4, TABLE5, mm_to_units
from .simulate import METHODS, Protocol, RowResult, run_rows

__all__ = [
    "TABLE2_D",
    "INTERPRETATIONS",
    "table2",
    "table4",
    "table5",
    "interpretation_study",
    "format_table",
    "reproduction_summary",
]

#: The paper's 11 values of d (Matlab units), Table 2.
TABLE2_D = tuple(r.d for r in TABLE2)


def _row_dict(row: RowResult, scale: float) -> dict:
    out = {"d": row.d * scale}
    for k in METHODS:
        out[k] = row.mean[k] * scale
    out["failures"] = dict(row.failures)
    out["trials"] = row.trials
    out["median"] = {k: row.median[k] * scale for k in METHODS}
    out["std"] = {k: row.std[k] * scale for k in METHODS}
    out["time_s"] = dict(row.time_s)
    if any(row.failures.values()):
        out["failure_reasons"] = {k: v[:2] for k, v in row.failure_reasons.items() if v}
    return out


def _header(name: str, units: str, trials: int, seed: int, protocol: Protocol, wall_s: float) -> dict:
    return {
        "table": name,
        "units": units,
        "trials": trials,
        "seed": seed,
        "protocol": asdict(protocol),
        "wall_time_s": wall_s,
    }


def table2(*, trials: int = 100, seed: int = 0, protocol: Protocol | None = None, progress: bool = False) -> dict:
    """Table 2: mean errors of O1, O2, O3 at the paper's 11 values of d, Matlab units.

    Parameters
    ----------
    trials : int
        Trials per value of d.
    seed : int
        The random seed.
    protocol : Protocol, optional
        The trials' protocol (default the paper's reading).
    progress : bool
        Show a tqdm bar on stderr.

    Returns
    -------
    dict
        The table: its name, units, trials, seed, protocol, wall time (s) and rows (ours
        beside the paper's values), JSON-ready.

    Raises
    ------
    ConfigError
        ``trials`` is not an integer >= 1.
    """
    protocol = protocol or Protocol()
    t0 = time.perf_counter()
    rows = run_rows(TABLE2_D, trials, seed, protocol, progress=progress, desc="table 2")
    out = _header("table2", "Matlab units", trials, seed, protocol, time.perf_counter() - t0)
    out["rows"] = []
    for row, paper in zip(rows, TABLE2):
        r = _row_dict(row, 1.0)
        r.update(paper_o1=paper.o1, paper_o2=paper.o2, paper_o3=paper.o3)
        out["rows"].append(r)
    return out


def table5(*, trials: int = 100, seed: int = 0, protocol: Protocol | None = None, progress: bool = False) -> dict:
    """Table 5: Table 2 in mm with the paper's 12.30233577 mm per unit (same trials).

    Parameters
    ----------
    trials : int
        Trials per value of d.
    seed : int
        The random seed.
    protocol : Protocol, optional
        The trials' protocol (default the paper's reading).
    progress : bool
        Show a tqdm bar on stderr.

    Returns
    -------
    dict
        The table: its name, units, trials, seed, protocol, wall time (s) and rows (ours
        beside the paper's values), JSON-ready.

    Raises
    ------
    ConfigError
        ``trials`` is not an integer >= 1.
    """
    protocol = protocol or Protocol()
    t0 = time.perf_counter()
    rows = run_rows(TABLE2_D, trials, seed, protocol, progress=progress, desc="table 5")
    out = _header("table5", "mm", trials, seed, protocol, time.perf_counter() - t0)
    out["mm_per_unit"] = MM_PER_UNIT
    out["rows"] = []
    for row, paper in zip(rows, TABLE5):
        r = _row_dict(row, MM_PER_UNIT)
        r["d_units"] = row.d
        r.update(paper_d_mm=paper.d_mm, paper_o1=paper.o1_mm, paper_o2=paper.o2_mm, paper_o3=paper.o3_mm)
        out["rows"].append(r)
    return out


def table4(
    *,
    trials: int = 1000,
    seed: int = 0,
    protocol: Protocol | None = None,
    progress: bool = False,
    d_mm: float = TABLE4["d_mm"],
) -> dict:
    """Table 4: mean and standard deviation of method 3's error at d = 0.05 mm, in mm.

    "d = 0.05 mm" is read literally: 0.05 mm = 0.004064 Matlab units.  (The paper's own
    Table 5 has 3.9e-7 mm at d = 0.0627 mm, next to Table 4's 4.0e-7 mm, so the literal
    reading is consistent with it; the 0.0501-unit row of Table 2, 0.616 mm, has 0.017 mm.)
    Methods 1 and 2 run on the same trials and are reported too (the paper gives none).

    Parameters
    ----------
    trials : int
        Trials per value of d.
    seed : int
        The random seed.
    protocol : Protocol, optional
        The trials' protocol (default the paper's reading).
    progress : bool
        Show a tqdm bar on stderr.
    d_mm : float
        The sample spacing, mm.

    Returns
    -------
    dict
        The table: its name, units, trials, seed, protocol, wall time (s) and rows (ours
        beside the paper's values), JSON-ready.

    Raises
    ------
    ConfigError
        ``trials`` is not an integer >= 1.
    """
    protocol = protocol or Protocol()
    t0 = time.perf_counter()
    d_units = mm_to_units(d_mm)
    (row,) = run_rows([d_units], trials, seed, protocol, progress=progress, desc="table 4")
    out = _header("table4", "mm", trials, seed, protocol, time.perf_counter() - t0)
    out["mm_per_unit"] = MM_PER_UNIT
    r = _row_dict(row, MM_PER_UNIT)
    r["d_units"] = d_units
    r.update(
        paper_o1=None,
        paper_o2=None,
        paper_o3=TABLE4["mean_mm"],
        paper_std_o3=TABLE4["std_mm"],
        paper_trials=TABLE4["trials"],
    )
    out["rows"] = [r]
    return out


#: Readings of the paper's method 3 that the study compares (name -> Protocol changes).
INTERPRETATIONS = {
    "arc, forward difference (default)": {},
    "arc, central difference": {"tangent": "central"},
    "uniform t, forward difference": {"sampling": "t"},
    "arc, forward, P_m/P_n 20 samples": {"offset_arc": None, "offset_points": 20},
    "uniform t, forward, 20 samples": {"sampling": "t", "offset_arc": None, "offset_points": 20},
    "uniform t, 2 Newton steps from O2 (closest)": {"sampling": "t", "newton_start": "method2", "newton_steps": 2},
}


def interpretation_study(*, trials: int = 30, seed: int = 0, progress: bool = False) -> dict:
    """Table 2 under each reading of :data:`INTERPRETATIONS`: name -> table2 dict.

    Parameters
    ----------
    trials : int
        Trials per value of d.
    seed : int
        The random seed.
    progress : bool
        Show tqdm bars on stderr.

    Returns
    -------
    dict
        Name of the reading -> :func:`table2`'s dict.
    """
    return {
        name: table2(trials=trials, seed=seed, protocol=Protocol(**changes), progress=progress)
        for name, changes in INTERPRETATIONS.items()
    }


# -- text ----------------------------------------------------------------------------------
def _g(x) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.3e}"


def format_table(tab: dict) -> str:
    """Our value beside the paper's for every cell, plus failures and times.

    Parameters
    ----------
    tab : dict
        :func:`table2`, :func:`table4` or :func:`table5`'s dict.

    Returns
    -------
    str
        The table as lines of text.
    """
    u = tab["units"]
    lines = [
        f"{tab['table']}: mean centre error in {u}, {tab['trials']} trials per row, "
        f"seed {tab['seed']}  (ours | paper; failures are counted, never averaged)"
    ]
    if tab["table"] == "table4":
        r = tab["rows"][0]
        lines.append(f"d = {r['d']:.4g} mm ({r['d_units']:.6g} units)")
        lines.append(
            f"  method 3  mean e = {_g(r['o3'])} | {_g(r['paper_o3'])}   "
            f"std s = {_g(r['std']['o3'])} | {_g(r['paper_std_o3'])}   "
            f"median {_g(r['median']['o3'])}   failures {r['failures']['o3']}"
        )
        lines.append(
            f"  method 1  mean {_g(r['o1'])}, method 2  mean {_g(r['o2'])} "
            f"(not in the paper)   failures {r['failures']['o1']}, {r['failures']['o2']}"
        )
        lines.append(f"  time per call: {1e6 * r['time_s']['o3']:.0f} us (method 3)")
        return "\n".join(lines)
    lines.append(
        f"{'d':>10} | {'O1 ours':>10} {'paper':>10} | {'O2 ours':>10} {'paper':>10} | "
        f"{'O3 ours':>10} {'paper':>10} | fail 1/2/3 | us/call 1/2/3"
    )
    for r in tab["rows"]:
        f = r["failures"]
        t = r["time_s"]
        lines.append(
            f"{r['d']:10.4g} | {_g(r['o1']):>10} {_g(r['paper_o1']):>10} | "
            f"{_g(r['o2']):>10} {_g(r['paper_o2']):>10} | {_g(r['o3']):>10} "
            f"{_g(r['paper_o3']):>10} | {f['o1']:>3}/{f['o2']}/{f['o3']:<3} | "
            f"{1e6 * t['o1']:.0f}/{1e6 * t['o2']:.0f}/{1e6 * t['o3']:.0f}"
        )
    return "\n".join(lines)


def reproduction_summary(*, trials: int = 20, seed: int = 0) -> str:
    """A few lines comparing our reproduction with the paper's headline figures.

    Runs Table 2 with ``trials`` trials per row (about 1 s for 20) and Table 4 with
    ``5 * trials`` trials.

    Parameters
    ----------
    trials : int
        Trials per row of Table 2.
    seed : int
        The random seed.

    Returns
    -------
    str
        The summary, lines of text.
    """
    t2 = table2(trials=trials, seed=seed)
    t4 = table4(trials=5 * trials, seed=seed)
    rows = t2["rows"]

    def ratio(k, sel):
        vals = [r[k] / r[f"paper_{k}"] for r in sel if r[k] is not None and math.isfinite(r[k])]
        return (min(vals), max(vals)) if vals else (math.nan, math.nan)

    large = [r for r in rows if r["d"] >= 5e-4]  # the linear regime of methods 1 and 2
    lo1, hi1 = ratio("o1", large)
    lo2, hi2 = ratio("o2", large)
    lo3, hi3 = ratio("o3", rows[:2])
    fails = {k: sum(r["failures"][k] for r in rows) for k in METHODS}
    small = rows[-1]
    r4 = t4["rows"][0]
    return "\n".join(
        [
            f"Table 2 ({trials} trials x 11 d, Matlab units), ours / paper for d >= 5e-4: "
            f"O1 {lo1:.2f}-{hi1:.2f}, O2 {lo2:.2f}-{hi2:.2f}; O3 at d = 0.1, 0.05: {lo3:.2f}-{hi3:.2f}",
            f"  O1 = d / 2, O3 = b d / 2 down to d = 2e-5 (forward-difference tangents); at "
            f"d = {small['d']:g}: O1 {small['o1']:.1e} | {small['paper_o1']:.1e}, "
            f"O3 {small['o3']:.1e} | {small['paper_o3']:.1e}",
            "  the paper's steep fall of O3 below d = 0.05 is not reproduced (docs/paper-reproduction.md)",
            f"Table 4 (d = 0.05 mm, {r4['trials']} trials): method 3 mean {r4['o3'] * 1e3:.3g} um "
            f"(paper {r4['paper_o3'] * 1e3:.3g} um), std {r4['std']['o3'] * 1e3:.3g} um "
            f"(paper {r4['paper_std_o3'] * 1e3:.3g} um)",
            f"failures (counted, never averaged): O1 {fails['o1']}, O2 {fails['o2']}, "
            f"O3 {fails['o3']} of {11 * trials} each",
        ]
    )
