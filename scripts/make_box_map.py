"""Write the marker map and the printable true-scale faces of a tagged box.

Usage: uv run python scripts/make_box_map.py --box-size-mm 600 --tag-size-mm 450 \
    --dictionary DICT_APRILTAG_36h11 --ids bottom=21,back=22,top=23,front=24,left=25,right=26 \
    --out box.parquet --pdf box_faces.pdf
The logic lives in extcal_graph.markers.box_print; docs/marker-map.md describes the output.
"""

import sys

from extcal_graph.markers.box_print import main

if __name__ == "__main__":
    sys.exit(main())
