# ruff: noqa  -- an experiment record
"""How far each logged run's epoch critic loss rose above the median of its previous 50 epochs (what
critic_loss_limit compares): the largest ratio and where, and the first epoch past 3x, 4x and 5x.

    python docs/run-logs/sac-humanoid-merged-memory/critic_loss_ratio.py METRICS.csv...
"""
import csv, statistics, sys
from collections import deque

for path in sys.argv[1:]:
    window, worst, first = deque(maxlen=50), (0.0, None), {3: None, 4: None, 5: None}
    for row in csv.DictReader(open(path)):
        value = row.get("train/critic_loss") or "nan"
        if value == "nan":
            continue
        loss, step = float(value), int(row["step"])
        if len(window) == 50:
            ratio = loss / statistics.median(window)
            worst = max(worst, (round(ratio, 2), step), key=lambda w: w[0])
            for k in first:
                if first[k] is None and ratio > k:
                    first[k] = step
        window.append(loss)
    print(path, "largest", worst, "first past", first)
