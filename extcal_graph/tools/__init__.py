"""User tools installed as console scripts: `extcal-graph-map` (marker maps and printable
faces/boards) and `extcal-graph-sim` (simulated sessions on disk)."""
