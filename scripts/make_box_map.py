"""Thin wrapper of `extcal-graph-map box` (extcal_graph/tools/map_cli.py):

uv run extcal-graph-map box --box-size-mm 600 --tag-size-mm 450 --out box.parquet
"""

import sys

from extcal_graph.tools.map_cli import main

if __name__ == "__main__":
    sys.exit(main(["box", *sys.argv[1:]]))
