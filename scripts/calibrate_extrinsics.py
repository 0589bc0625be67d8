#!/usr/bin/env python3
"""The seed's command line (`calibrate-extrinsics`), see docs/legacy-cli.md."""

import sys

from extcal_graph.legacy_cli import main

if __name__ == "__main__":
    sys.exit(main())
