"""Thin wrapper of the `extcal-graph-sim` console script (extcal_graph/tools/sim_cli.py):

uv run extcal-graph-sim OUT_DIR [--cameras 4 --frames 10 --seed 0]
"""

import sys

from extcal_graph.tools.sim_cli import main

if __name__ == "__main__":
    sys.exit(main())
