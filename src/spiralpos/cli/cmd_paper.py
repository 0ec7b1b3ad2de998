"""``spiralpos paper table2|table4|table5|figures``: the paper's simulations, reproduced.

Every table prints our value beside the paper's for every cell (``--json``: one JSON object
with ``"rows"``); a progress bar runs on stderr.  ``figures`` writes PNGs in the manner of
the paper's Figs. 10, 15 and 17, and the method-3 interpretation study, to ``--out``.
"""

from __future__ import annotations

import argparse

from ..errors import ConfigError

_TABLES = {"table2": 100, "table4": 1000, "table5": 100, "figures": 100}


def register(sub) -> None:
    p = sub.add_parser("paper", help="reproduce the paper's Tables 2, 4, 5 and Figs. 10, 15, 17",
                       description="Recompute the simulations of de Francisco Ortiz et al. "
                                   "(Sensors 2020) and print ours beside the paper's values.")
    p.add_argument("what", choices=sorted(_TABLES), help="which table, or the figures")
    # Numbers are checked in run(), not by argparse, so that bad values give the
    # dispatcher's one-line error (exit 2) rather than argparse's usage block.
    p.add_argument("--trials", default=None, metavar="N",
                   help="random trials per row (default 100; 1000 for table4)")
    p.add_argument("--seed", type=int, default=0, help="seed of every random draw (default 0)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.add_argument("--out", default="docs/img", metavar="DIR",
                   help="figures: where to write the PNGs (default docs/img)")
    p.add_argument("--sampling", choices=("arc", "t"), default="arc",
                   help="samples at equal arc length d (default) or equal steps of t")
    p.add_argument("--tangent", choices=("forward", "backward", "central"), default="forward",
                   help="Eq. (3) difference to the next (default), previous or both samples")
    p.add_argument("--offset-points", default=None, metavar="K",
                   help="P_m, P_n K samples from P0 at every d (default: 0.2 units of arc)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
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

    trials = (_positive_int("--trials", args.trials) if args.trials is not None
              else _TABLES[args.what])
    changes = {"sampling": args.sampling, "tangent": args.tangent}
    if args.offset_points is not None:
        changes.update(offset_arc=None,
                       offset_points=_positive_int("--offset-points", args.offset_points))
    protocol = Protocol(**changes)
    progress = not args.no_progress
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
