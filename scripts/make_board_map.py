#!/usr/bin/env python3
"""Thin wrapper of `extcal-graph-map board` (extcal_graph/tools/map_cli.py):

    uv run extcal-graph-map board --kind charuco --cols 7 --rows 5 --square-mm 40 \
        --marker-mm 30 --dictionary DICT_4X4_1000 --out board.parquet --png board.png
"""

import sys

from extcal_graph.tools.map_cli import main

if __name__ == "__main__":
    sys.exit(main(["board", *sys.argv[1:]]))
