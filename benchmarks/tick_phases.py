"""The tick compute time of a ``spheresim run --log F`` by the tick's phase in the source's
sample period: ``python benchmarks/tick_phases.py RUN.csv [--period 10]``.

With a 100-Hz source and a 1-kHz loop, the per-sample work (when it ran in the loop's ticks)
landed on the same one or two phases of every 10 ticks; this prints, per state, the p50 / p99 /
max of ``tick_us`` for each phase (tick index modulo ``--period``), the share of ticks over
100 µs, and the whole state's figures.
"""

import argparse
import csv
import sys

import numpy as np


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("log")
    p.add_argument("--period", type=int, default=10, help="ticks per source sample")
    a = p.parse_args(argv)
    states, tick = [], []
    with open(a.log, newline="") as fh:
        for row in csv.DictReader(fh):
            states.append(row["state"])
            tick.append(float(row["tick_us"]) if row["tick_us"] else np.nan)
    st, us = np.array(states), np.array(tick)
    k = np.arange(len(us))
    for state in dict.fromkeys(states):
        m = st == state
        if m.sum() < 10 * a.period:
            continue
        u = us[m]
        print(f"{state}: {m.sum()} ticks, p50 / p99 / max {np.percentile(u, 50):.0f} / "
              f"{np.percentile(u, 99):.0f} / {u.max():.0f} us, over 100 us "
              f"{100 * np.mean(u > 100):.1f} %")
        for ph in range(a.period):
            v = us[m & (k % a.period == ph)]
            if not v.size:
                continue
            print(f"  phase {ph}: p50 {np.percentile(v, 50):5.0f}  p99 {np.percentile(v, 99):6.0f}"
                  f"  max {v.max():7.0f} us  (> 100 us: {100 * np.mean(v > 100):4.1f} %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
