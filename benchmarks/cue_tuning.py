"""Cueing parameter tuning from a source checkout: ``python benchmarks/cue_tuning.py --grid
'{"onset_scale": [0.3, 1.0]}' [--mode perceptual] [--out DIR]``
(:mod:`spheresim.bench.cue_tuning`)."""

import sys

from spheresim.bench.cue_tuning import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
