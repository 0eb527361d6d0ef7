#!/usr/bin/env python3
"""Draws a chaos soak's timeline as SVG (no third-party packages): episodes acknowledged to the actors
and the learner's updates against time, each fault a shaded span (its own length, then the time until
the service recovered) labelled with its kind.

    scripts/chaos_timeline.py RUN_DIR [OUT.svg]     # RUN_DIR holds timeline.csv and faults.csv

scripts/chaos_soak.sh calls it at the end of a run; OUT defaults to RUN_DIR/timeline.svg.
"""
import csv
import sys
from pathlib import Path

W, H, LEFT, RIGHT, TOP, BOTTOM = 900, 420, 70, 70, 30, 60
COLORS = {"kill-actor": "#d62728", "kill-replay": "#9467bd", "kill-learner": "#8c564b", "pause": "#ff7f0e",
          "netcut": "#17becf", "flip-log": "#2ca02c"}


def main() -> None:
    if len(sys.argv) not in (2, 3):
        sys.exit(__doc__)
    run = Path(sys.argv[1])
    out = Path(sys.argv[2]) if len(sys.argv) == 3 else run / "timeline.svg"
    rows = list(csv.DictReader(open(run / "timeline.csv")))
    faults = list(csv.DictReader(open(run / "faults.csv")))
    if not rows:
        sys.exit(f"{run}/timeline.csv has no rows")
    t = [float(r["seconds"]) for r in rows]
    acked = [float(r["acked"]) for r in rows]
    updates = [(float(r["seconds"]), float(r["updates"])) for r in rows if r["updates"]]
    t_max = max(t) or 1.0
    a_max = max(acked) or 1.0
    u_max = max((u for _, u in updates), default=1.0) or 1.0
    pw, ph = W - LEFT - RIGHT, H - TOP - BOTTOM

    def x(s: float) -> float:
        return LEFT + pw * s / t_max

    def y(v: float, top: float) -> float:
        return TOP + ph * (1 - v / top)

    svg = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" font-family="sans-serif" '
           f'font-size="11"><rect width="{W}" height="{H}" fill="white"/>']
    for f in faults:
        start = float(f["seconds"])
        held = float(f["held_s"] or 0)
        rec = f["recovered_s"]
        end = start + held + (float(rec) if rec not in ("", "never") else t_max - start)
        color = COLORS.get(f["fault"], "#7f7f7f")
        svg.append(f'<rect x="{x(start):.1f}" y="{TOP}" width="{max(x(end) - x(start), 1.5):.1f}" height="{ph}" '
                   f'fill="{color}" fill-opacity="0.18"/>')
        svg.append(f'<line x1="{x(start):.1f}" x2="{x(start):.1f}" y1="{TOP}" y2="{TOP + ph}" stroke="{color}"/>')
        svg.append(f'<text x="{x(start) + 2:.1f}" y="{TOP + 10}" fill="{color}" font-size="9" '
                   f'transform="rotate(90 {x(start) + 2:.1f} {TOP + 10})">{f["fault"]}</text>')
    pts = " ".join(f"{x(a):.1f},{y(b, a_max):.1f}" for a, b in zip(t, acked))
    svg.append(f'<polyline points="{pts}" fill="none" stroke="#1f77b4" stroke-width="1.6"/>')
    pts = " ".join(f"{x(a):.1f},{y(b, u_max):.1f}" for a, b in updates)
    svg.append(f'<polyline points="{pts}" fill="none" stroke="#2ca02c" stroke-width="1.6"/>')
    svg.append(f'<rect x="{LEFT}" y="{TOP}" width="{pw}" height="{ph}" fill="none" stroke="black"/>')
    for i in range(6):
        s = t_max * i / 5
        svg.append(f'<text x="{x(s):.1f}" y="{TOP + ph + 15}" text-anchor="middle">{s / 60:.0f}</text>')
        svg.append(f'<text x="{LEFT - 5}" y="{y(a_max * i / 5, a_max) + 4:.1f}" text-anchor="end" '
                   f'fill="#1f77b4">{a_max * i / 5:.0f}</text>')
        svg.append(f'<text x="{LEFT + pw + 5}" y="{y(u_max * i / 5, u_max) + 4:.1f}" fill="#2ca02c">'
                   f'{u_max * i / 5:.0f}</text>')
    svg.append(f'<text x="{LEFT + pw / 2}" y="{H - 25}" text-anchor="middle">minutes</text>')
    svg.append(f'<text x="{LEFT}" y="{TOP - 10}" fill="#1f77b4">episodes acknowledged</text>')
    svg.append(f'<text x="{LEFT + pw}" y="{TOP - 10}" text-anchor="end" fill="#2ca02c">learner updates</text>')
    legend = "  ".join(f'<tspan fill="{c}">■ {k}</tspan>' for k, c in COLORS.items())
    svg.append(f'<text x="{LEFT}" y="{H - 8}">fault, shaded until recovered: {legend}</text>')
    svg.append("</svg>")
    out.write_text("\n".join(svg) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
