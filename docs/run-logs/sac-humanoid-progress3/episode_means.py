"""Training episodes of a run, averaged per block of env steps: length, reward components, distance, share fallen.

python docs/run-logs/sac-humanoid-progress3/episode_means.py RUN_DIR/episodes.csv [BLOCK_STEPS]   (default 50000)
Forward speed while up = distance / (length x 0.0165 s, the PyBullet humanoid's control step).
"""

import csv
import sys
from collections import defaultdict

path, width = sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 50000
blocks = defaultdict(list)
with open(path, newline="") as handle:
    for row in csv.DictReader(handle):
        blocks[int(float(row["step"])) // width].append(row)
for block, rows in sorted(blocks.items()):
    def mean(column: str, rows: list = rows) -> float:
        return sum(float(r[column]) for r in rows) / len(rows)
    fell = sum(r["terminated"] in ("1", "True", "true") for r in rows) / len(rows)
    print(f"{(block + 1) * width // 1000}k episodes={len(rows)} length={mean('length'):.0f} "
          f"progress={mean('reward_progress'):.0f} alive={mean('reward_alive'):.0f} "
          f"electricity={mean('reward_electricity_cost'):.0f} distance={mean('distance'):.2f} fell={fell:.2f}")
