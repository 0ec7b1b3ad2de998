"""PNG figures in the manner of the paper's Figs. 10, 15 and 17, and the method-3 study.

matplotlib is imported inside the functions (Agg backend), never at package import.
"""

from __future__ import annotations

from pathlib import Path

from .data import MM_PER_UNIT, TABLE2, TABLE5
from .reproduce import interpretation_study, table2

__all__ = ["write_figures"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _finite(xs, ys):
    pts = [(x, y) for x, y in zip(xs, ys) if y is not None and y == y and y > 0]
    return [p[0] for p in pts], [p[1] for p in pts]


def _annotated(ax, tab: dict, key: str, scale: float, label: str, style: str):
    d = [r["d"] * scale for r in tab["rows"]]
    y = [r[key] * scale if r[key] is not None else None for r in tab["rows"]]
    xs, ys = _finite(d, y)
    ax.loglog(xs, ys, style, label=label)
    for r in tab["rows"]:
        if r[key] is not None and r[key] == r[key] and r[key] > 0:
            ax.annotate(
                f"{1e6 * r['time_s'][key]:.0f} us",
                (r["d"] * scale, r[key] * scale),
                textcoords="offset points",
                xytext=(4, -10),
                fontsize=7,
                color="0.3",
            )


def _fig_single(plt, tab: dict, key: str, paper_vals, title: str, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(6.4, 4.6), dpi=110)
    _annotated(ax, tab, key, 1.0, f"ours ({tab['trials']} trials per point)", "o-")
    ax.loglog([r.d for r in TABLE2], paper_vals, "s--", mfc="none", label="paper, Table 2")
    ax.set_xlabel("distance d between consecutive samples (Matlab units)")
    ax.set_ylabel("mean centre error (Matlab units)")
    ax.set_title(title + "\n(labels: our mean time per call)", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def write_figures(
    out_dir: Path, *, trials: int = 100, seed: int = 0, progress: bool = False, study_trials: int | None = None
) -> list[Path]:
    """Write the reproduction's figures into ``out_dir``.

    paper-fig10-method1.png, paper-fig15-method3.png, paper-fig17-mm.png and
    paper-o3-interpretations.png.

    Parameters
    ----------
    out_dir : Path
        The folder (made when missing).
    trials : int
        Trials per value of d of Table 2.
    seed : int
        The random seed.
    progress : bool
        Show tqdm bars on stderr.
    study_trials : int, optional
        Trials per row of the interpretation study (default a third of ``trials``, at
        least 10).

    Returns
    -------
    list of Path
        The figures written.
    """
    plt = _plt()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    tab = table2(trials=trials, seed=seed, progress=progress)
    paths = [
        _fig_single(
            plt,
            tab,
            "o1",
            [r.o1 for r in TABLE2],
            "Method 1 (cf. paper Fig. 10): error of O1 against d",
            out_dir / "paper-fig10-method1.png",
        ),
        _fig_single(
            plt,
            tab,
            "o3",
            [r.o3 for r in TABLE2],
            "Method 3 (cf. paper Fig. 15): error of O3 against d",
            out_dir / "paper-fig15-method3.png",
        ),
    ]
    # Fig. 17: all three methods in mm.
    fig, ax = plt.subplots(figsize=(6.4, 4.6), dpi=110)
    for key, colour in (("o1", "C0"), ("o2", "C1"), ("o3", "C2")):
        xs, ys = _finite([r["d"] * MM_PER_UNIT for r in tab["rows"]], [r[key] * MM_PER_UNIT for r in tab["rows"]])
        ax.loglog(xs, ys, "o-", color=colour, label=f"{key.upper()} ours")
        ax.loglog(
            [r.d_mm for r in TABLE5],
            [getattr(r, f"{key}_mm") for r in TABLE5],
            "s--",
            color=colour,
            mfc="none",
            label=f"{key.upper()} paper (Table 5)",
        )
    ax.set_xlabel("distance d between consecutive samples (mm)")
    ax.set_ylabel("mean centre error (mm)")
    ax.set_title("Errors of O1, O2, O3 in mm (cf. paper Fig. 17), 1 unit = 12.30233577 mm", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    path = out_dir / "paper-fig17-mm.png"
    fig.savefig(path)
    plt.close(fig)
    paths.append(path)
    # The interpretation study of method 3.
    study = interpretation_study(trials=study_trials or max(10, trials // 3), seed=seed, progress=progress)
    fig, ax = plt.subplots(figsize=(7.0, 5.0), dpi=110)
    ax.loglog([r.d for r in TABLE2], [r.o3 for r in TABLE2], "ks-", lw=2, label="paper, Table 2")
    for i, (name, t) in enumerate(study.items()):
        xs, ys = _finite([r["d"] for r in t["rows"]], [r["o3"] for r in t["rows"]])
        fails = sum(r["failures"]["o3"] for r in t["rows"])
        ax.loglog(xs, ys, "o-", color=f"C{i}", ms=4, label=f"{name}" + (f" ({fails} failures)" if fails else ""))
    ds = [r.d for r in TABLE2]
    ax.loglog(ds, [0.025 * d for d in ds], ":", color="0.5", label="b d / 2")
    ax.set_xlabel("distance d between consecutive samples (Matlab units)")
    ax.set_ylabel("mean error of O3 (Matlab units)")
    ax.set_title("Method 3 under each reading of the paper (failures are left out)", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path = out_dir / "paper-o3-interpretations.png"
    fig.savefig(path)
    plt.close(fig)
    paths.append(path)
    return paths
