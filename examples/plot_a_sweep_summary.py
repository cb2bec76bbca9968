"""Plot a sweep summary: one metric of ``summary.csv`` against a swept key, mean and spread over seeds.

``summary.csv`` is what ``python -m stages.summary artifacts/sweeps/<study>`` writes (``make studies``).

    python examples/plot_a_sweep_summary.py artifacts/sweeps/noise/summary.csv \\
        --against simulate.measurement_noise.level --metric nrmse_mean_h150 --out noise.png
"""

from __future__ import annotations

import argparse
import csv

from pipeline import sweeps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("summary", help="a sweep's summary.csv")
    parser.add_argument("--against", required=True, help="the swept key on the x axis")
    parser.add_argument("--metric", required=True, help="the column plotted")
    parser.add_argument("--by", action="append", default=[], help="one line per value of this key")
    parser.add_argument("--out", default="summary.png", help="figure file (default summary.png)")
    parser.add_argument("--logx", action="store_true", help="logarithmic x axis")
    args = parser.parse_args()

    with open(args.summary, newline="") as fh:
        rows = [{k: sweeps.parse_value(v) for k, v in row.items()} for row in csv.DictReader(fh)]
    stats = sweeps.group_stats(rows, args.metric, args.against, args.by)
    for s in stats:
        print(f"{args.against} = {s[args.against]}: {args.metric} mean {s['mean']:.4g} (n = {s['n']})")
    fig = sweeps.plot_against(stats, args.metric, args.against, args.by, logx=args.logx)
    fig.savefig(args.out)
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
