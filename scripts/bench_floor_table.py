#!/usr/bin/env python3
"""The ratios of scripts/bench_floor.sh as Markdown: contactd over its peers, round by round.

Each ratio divides a contactd run by the peer run of the same round and period (the runs
alternate, so a peer ran within a minute of the run it is compared with). Usage:
    scripts/bench_floor_table.py target/bench_floor.jsonl
"""
import json
import sys


def main(path):
    rows = [json.loads(l) for l in open(path) if l.startswith("{")]
    by = {}
    for r in rows:
        by.setdefault((r["period_ms"], r["round"]), {})[r["variant"]] = r
    periods = sorted({p for p, _ in by}, reverse=True)

    def ratio(run, peer, get):
        try:
            a, b = get(run), get(peer)
        except (KeyError, TypeError):
            return None
        if a is None or b is None or b == 0:
            return None
        return a / b

    cpu = lambda r: r["cpu_us_cycle"]
    metrics = [
        ("CPU, no model / floor", "nomodel", "floor", cpu, "≤ 1.3"),
        ("CPU, no model / floor_rt", "nomodel", "floor_rt", cpu, "(like for like)"),
        ("CPU, full / floor", "full", "floor", cpu, "≤ 2"),
        ("CPU, full / floor_fanout_rt", "full", "floor_fanout_rt", cpu, "(like for like)"),
        ("wake-ups, no model / floor", "nomodel", "floor", lambda r: r["vcs_cycle"], ""),
        ("wake-ups, full / floor_fanout_rt", "full", "floor_fanout_rt", lambda r: r["vcs_cycle"], ""),
        ("RTT p50, no model / floor_rt", "nomodel", "floor_rt", lambda r: r["rtt_us"]["p50"], "≤ 1.2"),
        ("RTT p99, no model / floor_rt", "nomodel", "floor_rt", lambda r: r["rtt_us"]["p99"], "≤ 1.2"),
        ("RTT p50, full / floor_fanout_rt", "full", "floor_fanout_rt", lambda r: r["rtt_us"]["p50"], "≤ 1.2"),
        ("RTT p99, full / floor_fanout_rt", "full", "floor_fanout_rt", lambda r: r["rtt_us"]["p99"], "≤ 1.2"),
        ("reply p99.9, no model / floor_rt", "nomodel", "floor_rt", lambda r: r["reply_us"]["p999"], "≤ 2"),
        ("reply p99.9, full / floor_fanout_rt", "full", "floor_fanout_rt", lambda r: r["reply_us"]["p999"], "≤ 2"),
    ]
    for p in periods:
        rounds = sorted(k for q, k in by if q == p)
        print(f"\n**{1000 // p} Hz** ({p} ms), {len(rounds)} round(s)\n")
        print("| ratio | " + " | ".join(f"round {k}" for k in rounds) + " | goal |")
        print("|---|" + "---|" * len(rounds) + "---|")
        for name, run, peer, get, goal in metrics:
            cells = []
            for k in rounds:
                d = by[(p, k)]
                v = ratio(d.get(run), d.get(peer), get) if run in d and peer in d else None
                cells.append("–" if v is None else f"{v:.2f}")
            print(f"| {name} | " + " | ".join(cells) + f" | {goal} |")
        subs = [by[(p, k)].get("full", {}).get("sub_p99_us") for k in rounds]
        print(f"| wrench → subscriber sent p99, µs (period {p * 1000} µs) | "
              + " | ".join("–" if v is None else f"{v:.0f}" for v in subs)
              + f" | ≤ {p * 1000} at 1 kHz |")
        print("\n| run | " + " | ".join(f"round {k}" for k in rounds) + " |")
        print("|---|" + "---|" * len(rounds))
        for v in ("floor", "floor_rt", "nomodel", "floor_fanout_rt", "full"):
            cells = []
            for k in rounds:
                r = by[(p, k)].get(v)
                cells.append("–" if r is None else
                             f"{r['cpu_us_cycle']:.1f} µs, {r['vcs_cycle']:.2f} vcs, "
                             f"RTT {r['rtt_us']['p50']:.0f}/{r['rtt_us']['p99']:.0f}, "
                             f"reply p99.9 {r['reply_us']['p999']}, answered {r['answer_rate']:.4f}")
            print(f"| {v} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main(sys.argv[1])
