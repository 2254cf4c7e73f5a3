# ruff: noqa  -- an experiment record
"""How far each logged run's epoch critic loss rose above the median of its previous (up to) 50 epochs (what
critic_loss_limit compares): the largest ratio and where, and the first epoch past 3x, 4x and 5x.

    python docs/run-logs/sac-humanoid-merged-memory/critic_loss_ratio.py [--from N] [--resets S1,S2,...] METRICS.csv...

--from N: compare from N epochs in the window on (default 50, the eleventh session's rule; the twelfth's code: 10).
--resets: the window starts afresh at the first row after each of these steps (the run's resumes, as the code's
window does); without it one window per CSV.
"""
import csv, statistics, sys
from collections import deque

args = sys.argv[1:]
start, resets = 50, []
while args[:1] in (["--from"], ["--resets"]):
    if args[0] == "--from":
        start = int(args[1])
    else:
        resets = [int(r) for r in args[1].split(",")]
    args = args[2:]
for path in args:
    window, worst, first, pending = deque(maxlen=50), (0.0, None), {3: None, 4: None, 5: None}, list(resets)
    for row in csv.DictReader(open(path)):
        value = row.get("train/critic_loss") or "nan"
        if value == "nan":
            continue
        loss, step = float(value), int(row["step"])
        while pending and step > pending[0]:
            pending, window = pending[1:], deque(maxlen=50)
        if len(window) >= start:
            ratio = loss / statistics.median(window)
            worst = max(worst, (round(ratio, 2), step), key=lambda w: w[0])
            for k in first:
                if first[k] is None and ratio > k:
                    first[k] = step
        window.append(loss)
    print(path, "largest", worst, "first past", first)
