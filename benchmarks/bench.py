"""`apricot bench` without the console script: the same code, the same options.

    python benchmarks/bench.py --device cuda --json OUT.json --plot OUT.png

Raw MuJoCo-Warp (mujoco_warp.step x 6) and apricot's env step on the same Model/Data and world
count, in one process, with the per-part breakdown, policy inference and PPO training
throughput; see benchmarks/RESULTS.md for the columns.
"""

from __future__ import annotations

import sys

from apricot.cli import main

if __name__ == "__main__":
  sys.exit(main(["bench", *sys.argv[1:]]))
