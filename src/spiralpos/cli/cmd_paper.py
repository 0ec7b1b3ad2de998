"""``spiralpos paper table2|table4|table5|figures``: the paper's simulations, reproduced.

Every table prints our value beside the paper's for every cell (``--json``: one JSON object
with ``"rows"``); a progress bar runs on stderr.  ``figures`` writes PNGs in the manner of
the paper's Figs. 10, 15 and 17, and the method-3 interpretation study, to ``--out``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import ConfigError

_TABLES = {"table2": 100, "table4": 1000, "table5": 100, "figures": 100, "centre": 0}


def register(sub) -> None:
    p = sub.add_parser(
        "paper",
        help="reproduce the paper's Tables 2, 4, 5 and Figs. 10, 15, 17",
        description="Recompute the simulations of de Francisco Ortiz et al. "
        "(Sensors 2020) and print ours beside the paper's values.",
    )
    p.add_argument(
        "what", choices=sorted(_TABLES), help="which table, the figures, or 'centre' (the three methods on your points)"
    )
    # Numbers are checked in run(), not by argparse, so that bad values give the
    # dispatcher's one-line error (exit 2) rather than argparse's usage block.
    p.add_argument("--trials", default=None, metavar="N", help="random trials per row (default 100; 1000 for table4)")
    p.add_argument("--seed", type=int, default=0, help="seed of every random draw (default 0)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.add_argument(
        "--out", default="docs/img", metavar="DIR", help="figures: where to write the PNGs (default docs/img)"
    )
    p.add_argument(
        "--sampling",
        choices=("arc", "t"),
        default="arc",
        help="samples at equal arc length d (default) or equal steps of t",
    )
    p.add_argument(
        "--tangent",
        choices=("forward", "backward", "central"),
        default="forward",
        help="Eq. (3) difference to the next (default), previous or both samples",
    )
    p.add_argument(
        "--offset-points",
        default=None,
        metavar="K",
        help="P_m, P_n K samples from P0 at every d (default: 0.2 units of arc)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument(
        "--points",
        metavar="FILE",
        help="centre: text file of x y per line (comma or blank separated), samples "
        "in order along the curve, Matlab frame (y up)",
    )
    p.add_argument(
        "--roi-centre",
        nargs=2,
        default=None,
        metavar=("X", "Y"),
        help="centre: the ROI centre P_c (default: the middle of the points' box)",
    )
    p.add_argument(
        "--b", default="0.05", help="centre: spiral divergence b for methods 1, 2 (alpha = arctan(1/b); default 0.05)"
    )
    p.set_defaults(func=run)


def _positive_int(option: str, text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise ConfigError(option, text, "an integer >= 1") from None
    if n < 1:
        raise ConfigError(option, n, "an integer >= 1")
    return n


def run(args: argparse.Namespace) -> int:
    from ..paper import reproduce
    from ..paper.simulate import Protocol

    trials = _positive_int("--trials", args.trials) if args.trials is not None else _TABLES[args.what]
    changes = {"sampling": args.sampling, "tangent": args.tangent}
    if args.offset_points is not None:
        changes.update(offset_arc=None, offset_points=_positive_int("--offset-points", args.offset_points))
    protocol = Protocol(**changes)
    progress = not args.no_progress
    if args.what == "centre":
        return _centre(args, protocol)
    if args.what == "figures":
        from pathlib import Path

        from ..paper.figures import write_figures

        paths = write_figures(Path(args.out), trials=trials, seed=args.seed, progress=progress)
        if args.json:
            from .common import print_json

            print_json({"figures": [str(p) for p in paths], "trials": trials, "seed": args.seed})
        else:
            for path in paths:
                print(path)
        return 0
    fn = {"table2": reproduce.table2, "table4": reproduce.table4, "table5": reproduce.table5}[args.what]
    tab = fn(trials=trials, seed=args.seed, protocol=protocol, progress=progress)
    if args.json:
        from .common import print_json

        print_json(tab)
    else:
        print(reproduce.format_table(tab))
    return 0


def _float(option: str, text) -> float:
    import math

    try:
        v = float(text)
    except (TypeError, ValueError):
        raise ConfigError(option, text, "a finite number") from None
    if not math.isfinite(v):
        raise ConfigError(option, text, "a finite number")
    return v


def _centre(args: argparse.Namespace, protocol) -> int:
    """The three methods on the user's samples; one line (or JSON object) per method."""
    import math

    import numpy as np

    from ..paper import methods as m

    if not args.points:
        raise ConfigError("--points", None, "a file of samples (x y per line) for 'centre'")
    text = Path(args.points).read_text(encoding="utf-8").replace(",", " ")
    try:
        pts = np.array(
            [
                [float(v) for v in line.split()]
                for line in text.splitlines()
                if line.strip() and not line.lstrip().startswith("#")
            ],
            dtype=float,
        )
    except ValueError:
        raise ConfigError("--points", args.points, "lines of two numbers x y") from None
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 3:
        raise ConfigError("--points", args.points, "at least 3 lines of two numbers x y")
    if not np.all(np.isfinite(pts)):
        raise ConfigError("--points", args.points, "finite coordinates (no NaN or inf)")
    if args.roi_centre is None:
        pc = tuple(0.5 * (pts.min(axis=0) + pts.max(axis=0)))
    else:
        pc = (_float("--roi-centre", args.roi_centre[0]), _float("--roi-centre", args.roi_centre[1]))
    b = _float("--b", args.b)
    if b <= 0:
        raise ConfigError("--b", b, "a finite number > 0")
    alpha = math.atan(1.0 / b)
    k = protocol.offset_points
    common = dict(offset_points=k, tangent=protocol.tangent)
    results = {
        "o1": m.method1_tangent_slope(pts, pc, alpha_rad=alpha, **common),
        "o2": m.method2_compensated_slope(pts, pc, alpha_rad=alpha, offset_points=k),
        "o3": m.method3_general_system(pts, pc, **common),
    }
    if args.json:
        from .common import print_json

        print_json(
            {
                "roi_centre": list(pc),
                "b": b,
                "offset_points": k,
                "methods": {
                    key: {
                        "centre": list(r.centre),
                        "success": r.success,
                        "message": r.message,
                        "iterations": r.iterations,
                        "indices": list(r.indices),
                        "rounding_bound": r.rounding_bound,
                        "alpha_rad": r.alpha_rad,
                    }
                    for key, r in results.items()
                },
            }
        )
    else:
        for key, r in results.items():
            where = f"({r.centre[0]:.9g}, {r.centre[1]:.9g})" if r.success else "-"
            print(f"{key.upper()}: {where}  {'ok' if r.success else 'FAILED'}: {r.message}")
    return 0 if any(r.success for r in results.values()) else 1
