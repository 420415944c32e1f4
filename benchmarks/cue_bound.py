"""The best trade any cueing can reach on the cue-quality flights (linearised cockpit, no machine
limits): ``python benchmarks/cue_bound.py [--only loop,coordinated-turn] [--out DIR]``
(:mod:`spheresim.bench.cue_bound`)."""

import sys

from spheresim.bench.cue_bound import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
