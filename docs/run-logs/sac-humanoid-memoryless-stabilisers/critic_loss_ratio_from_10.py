# ruff: noqa  -- an experiment record
"""critic_loss_limit calibration with the check from MIN epochs on (median of up to the last 50; one window per CSV,
not reset at resumes): python critic_loss_ratio_from_10.py 10 METRICS.csv..."""
import csv, statistics, sys
from collections import deque
MIN = int(sys.argv[1])
for path in sys.argv[2:]:
    window, worst, first, n = deque(maxlen=50), (0.0, None), {3: None, 4: None}, 0
    prev_step = None
    for row in csv.DictReader(open(path)):
        value = row.get("train/critic_loss") or "nan"
        if value == "nan":
            continue
        loss, step = float(value), int(row["step"])
        if len(window) >= MIN:
            ratio = loss / statistics.median(window)
            worst = max(worst, (round(ratio, 2), step), key=lambda w: w[0])
            for k in first:
                if first[k] is None and ratio > k:
                    first[k] = step
        window.append(loss)
    print(path.split("runs-shared/")[-1][:70], "largest", worst, "first past", first)
