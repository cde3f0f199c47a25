#!/usr/bin/env python3
"""Rebuilds docs/benchmarks.md from docs/bench/_head.md (machine, headline table) and the
per-area sections docs/bench/<area>.md (each kept next to the code it measures), demoting
each section's headings by one level. Run after editing any of them."""
import os

root = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
bench = os.path.join(root, "docs", "bench")
out = [open(os.path.join(bench, "_head.md")).read()]
for area in ["fri", "gmm", "classifier", "sim", "emulator", "daemon", "publish", "prior", "recording"]:
    path = os.path.join(bench, f"{area}.md")
    if not os.path.exists(path):
        continue
    fence, lines = False, []
    for line in open(path).read().splitlines():
        if line.startswith("```"):
            fence = not fence
        if not fence and line.startswith("#"):
            line = "#" + line
        lines.append(line)
    out.append("\n" + "\n".join(lines) + "\n")
open(os.path.join(root, "docs", "benchmarks.md"), "w").write("\n".join(out))
