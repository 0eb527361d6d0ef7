#!/usr/bin/env python3
"""Does a water-maze policy return from memory? Reads the CSV of `hippo eval RUN --attempts-csv FILE`.

For each attempt (1 = the first search, 2 and 3 = after the first and second relocation) it prints:
- the steps to the platform: mean, quartiles, and how many attempts took 60 steps or more;
- the straight-line bound (the CSV's `straight_steps`, from `learner::eval::straight_line_steps`): the
  fewest steps from rest that cover the attempt's start distance to the platform's edge on the straight
  line to its centre, as the task steps; the oracle that sees the platform takes about 9 steps;
- the heading error: degrees between the first 3 steps' displacement and the direction of the
  episode's own platform, beside the same towards other episodes' platforms (each start paired with 20
  platforms drawn from the other episodes, each one it could have had: at least 0.4 from it). On attempt 1
  the two must agree, since nothing tells the policy where the platform is; the gap on attempts 2 and 3
  is what memory adds to the direction it sets off in.

Standard library only: python3 scripts/watermaze_attempts.py FILE.csv
"""

import csv
import math
import random
import statistics as st
import sys


def heading_error(row, px, py):
    x, y, hx, hy = (float(row[k]) for k in ("start_x", "start_y", "after_x", "after_y"))
    d = math.atan2(hy - y, hx - x) - math.atan2(py - y, px - x)
    return abs(math.degrees(math.atan2(math.sin(d), math.cos(d))))


def main(path):
    rows = list(csv.DictReader(open(path, newline="")))
    if not rows or "straight_steps" not in rows[0]:
        sys.exit(f"{path}: not a CSV written by `hippo eval --attempts-csv`")
    platforms = {r["episode"]: (float(r["platform_x"]), float(r["platform_y"])) for r in rows}
    episodes = sorted(platforms)
    rng = random.Random(0)
    print(f"{path}: {len(platforms)} episodes")
    for k in (1, 2, 3):
        attempt = [r for r in rows if int(r["attempt"]) == k]
        done = [r for r in attempt if r["steps"]]
        if len(done) < 2:
            continue
        steps = [int(r["steps"]) for r in done]
        bound = [int(r["straight_steps"]) for r in done]
        q1, q2, q3 = st.quantiles(steps, n=4)
        long = sum(s >= 60 for s in steps) / len(steps)
        print(f"attempt {k}: reached in {len(done)} of {len(attempt)}: steps mean {st.mean(steps):.1f}, "
              f"quartiles {q1:.0f} / {q2:.0f} / {q3:.0f}, 60 or more {long:.0%}; "
              f"straight-line bound mean {st.mean(bound):.1f}")
        headed = [r for r in attempt if r["heading_error"]]
        own = [float(r["heading_error"]) for r in headed]
        other = []
        for r in headed:
            x, y = float(r["start_x"]), float(r["start_y"])
            for _ in range(20):
                episode = rng.choice(episodes)
                px, py = platforms[episode]
                if episode != r["episode"] and math.hypot(x - px, y - py) >= 0.4:
                    other.append(heading_error(r, px, py))
        within = lambda v: sum(e <= 30 for e in v) / len(v)
        print(f"           heading error: own platform mean {st.mean(own):.0f} deg ({within(own):.0%} within 30), "
              f"other episodes' platforms {st.mean(other):.0f} deg ({within(other):.0%} within 30)")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(sys.argv[1])
