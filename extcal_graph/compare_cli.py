"""`extcal-graph-compare A.json B.json [more.json ...]`: every later result against the first,
per camera relative to a reference camera both determine (docs/compare.md).

Exit codes (docs/exit-codes.md): 0 every camera consistent, 3 at least one camera differs
(chi-square(6) 99 %), 2 bad command line, 4 a result file that cannot be read."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from extcal_graph.compare import compare_files
from extcal_graph.errors import ExitCode, InputError
from extcal_graph.report.compare import comparison_json, comparison_table
from extcal_graph.report.json_out import write_json_atomic

USAGE = "extcal-graph-compare A.json B.json [C.json ...] [--reference CAM] [--json] [--out FILE]"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="extcal-graph-compare", usage=USAGE, description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("results", nargs="+", type=Path, help="result JSON files (the first is A)")
    ap.add_argument("--reference", help="reference camera (default: a camera both determine)")
    ap.add_argument("--json", action="store_true", help="print the JSON instead of the table")
    ap.add_argument("--out", type=Path, help="also write the JSON to this file")
    args = ap.parse_args(argv)
    try:
        comparisons = compare_files(args.results, args.reference)
    except InputError as exc:
        print(f"error: {exc.message}", file=sys.stderr)
        return int(exc.exit_code)
    doc = comparison_json(comparisons)
    if args.out is not None:
        write_json_atomic(doc, args.out)
    print(json.dumps(doc, indent=2) if args.json else comparison_table(comparisons), end="\n")
    return int(ExitCode.OK if doc["all_consistent"] else ExitCode.GATE_FAILED)


if __name__ == "__main__":
    sys.exit(main())
