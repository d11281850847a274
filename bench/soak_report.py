#!/usr/bin/python3
"""Summary, plot and verdict of a soak run (bench/soak.sh).

Reads DIR/samples.csv (the server's /proc figures and /metrics every few seconds) and
DIR/load.json (apbr-load's report) and writes:
  summary.md   RSS at start / after warm-up / at the end and its slope per hour, threads and open
               files, frames, fps, latency, longest gap, errors unexpected and expected (per kind of
               bad message), GPU budget use against the total, and the checks
  soak.png     RSS and sessions over time (and the GPU budget in use)

    soak_report.py DIR --command C --started T --ended T --load-start L --load-end L --gl G
                   --host H --server-died 0|1 --server-rc RC --load-rc RC --malformed-rate R

Exits 1, naming each failed check, if the server died, apbr-load failed, any unexpected error
happened, a session was refused or failed or stopped rendering, or the budget was exceeded.
"""
import argparse
import csv
import json
import os
import sys

# Warm-up: the first sixth of the run (at least a minute). The brick and particle caches fill in
# it, so RSS growth there is expected; the slope is fitted to what follows.
WARMUP_FRACTION = 1.0 / 6.0
WARMUP_MIN_S = 60.0


def read_samples(path):
    rows = []
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            parsed = {"phase": row["phase"]}
            for key, value in row.items():
                if key == "phase":
                    continue
                try:
                    parsed[key] = float(value)
                except (TypeError, ValueError):
                    parsed[key] = None
            rows.append(parsed)
    return rows


def slope_per_hour(points):
    """Least-squares slope of (t_s, y) in y per hour; None with fewer than 3 points."""
    if len(points) < 3:
        return None
    n = len(points)
    mt = sum(t for t, _ in points) / n
    my = sum(y for _, y in points) / n
    den = sum((t - mt) ** 2 for t, _ in points)
    if den <= 0:
        return None
    return sum((t - mt) * (y - my) for t, y in points) / den * 3600.0


def mib(kib):
    return None if kib is None else kib / 1024.0


def fmt(v, digits=1, unit=""):
    return "-" if v is None else f"{v:.{digits}f}{unit}"


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("dir")
    for name in ["command", "started", "ended", "load-start", "load-end", "gl", "host", "server-rc"]:
        parser.add_argument("--" + name, default="")
    parser.add_argument("--server-died", type=int, default=0)
    parser.add_argument("--load-rc", type=int, default=0)
    parser.add_argument("--malformed-rate", type=float, default=0.0)
    args = parser.parse_args()

    failures = []
    samples = read_samples(os.path.join(args.dir, "samples.csv"))
    load_path = os.path.join(args.dir, "load.json")
    report = None
    if os.path.exists(load_path):
        try:
            with open(load_path) as f:
                report = json.load(f)
        except ValueError as e:
            failures.append(f"load.json is not JSON: {e}")
    else:
        failures.append("apbr-load wrote no load.json (see load.txt)")
    if args.server_died:
        failures.append(f"the server died during the run (exit status {args.server_rc or 'unknown'}; see server.log)")
    if args.load_rc != 0:
        failures.append(f"apbr-load exited with status {args.load_rc} (see load.txt)")

    idle = [s for s in samples if s["phase"] == "idle"]
    # Under load: while sessions are open. The samples between the last session's end and
    # apbr-load's exit belong with "after".
    during = [s for s in samples if s["phase"] == "load" and s["rss_kib"] is not None and (s["sessions"] or 0) > 0]
    last = during[-1]["t_s"] if during else 0.0
    after = [s for s in samples if s["rss_kib"] is not None and s["t_s"] > last and
             (s["phase"] == "after" or (s["phase"] == "load" and not s["sessions"]))]
    duration = report["duration_s"] if report else (during[-1]["t_s"] if during else 0.0)
    warmup = max(WARMUP_MIN_S, WARMUP_FRACTION * duration)
    settled = [s for s in during if s["t_s"] >= warmup]
    rss_start = mib(idle[0]["rss_kib"]) if idle else None
    rss_warm = mib(settled[0]["rss_kib"]) if settled else None
    rss_end = mib(during[-1]["rss_kib"]) if during else None
    rss_max = max((mib(s["rss_kib"]) for s in during), default=None)
    rss_after = mib(after[-1]["rss_kib"]) if after else None
    slope = slope_per_hour([(s["t_s"], mib(s["rss_kib"])) for s in settled])
    half = [s for s in settled if s["t_s"] >= (warmup + duration) / 2.0]
    slope_late = slope_per_hour([(s["t_s"], mib(s["rss_kib"])) for s in half])

    def series(key):
        return [s[key] for s in during if s.get(key) is not None]

    threads, files = series("threads"), series("open_files")
    budget_used = series("budget_used_bytes")
    budget_total = series("budget_bytes")
    over = sum(1 for s in during if s.get("budget_used_bytes") is not None and s.get("budget_bytes") is not None
               and s["budget_used_bytes"] > s["budget_bytes"])

    lines = ["# Soak run", ""]
    lines.append(f"- command: `{args.command}`")
    lines.append(f"- started {args.started}, ended {args.ended}; host: {args.host}; GL renderer: {args.gl}")
    lines.append(f"- load average (1, 5, 15 min) at start: {args.load_start}; at the end: {args.load_end}")
    lines.append(f"- {len(samples)} samples of the server ({len(during)} during the load); warm-up: the first "
                 f"{warmup:.0f} s")
    lines.append("")
    lines.append("| server | start (idle) | after warm-up | max | end of load | after the sessions closed | slope after warm-up | slope, last half |")
    lines.append("|---|---:|---:|---:|---:|---:|---:|---:|")
    lines.append(f"| RSS MiB | {fmt(rss_start)} | {fmt(rss_warm)} | {fmt(rss_max)} | {fmt(rss_end)} | {fmt(rss_after)} | "
                 f"{fmt(slope, 1, ' MiB/h')} | {fmt(slope_late, 1, ' MiB/h')} |")
    if threads:
        lines.append(f"| threads | {fmt(idle[0]['threads'] if idle else None, 0)} | - | {max(threads):.0f} | "
                     f"{threads[-1]:.0f} | {fmt(after[-1]['threads'] if after else None, 0)} | - | - |")
    if files:
        lines.append(f"| open files | {fmt(idle[0]['open_files'] if idle else None, 0)} | - | {max(files):.0f} | "
                     f"{files[-1]:.0f} | {fmt(after[-1]['open_files'] if after else None, 0)} | - | - |")
    lines.append("")

    if report:
        t, m, bad = report["total"], report["metrics"], report.get("malformed", {})
        lat = t["latency"]
        admitted = report["sessions_requested"] - t["refusals"]
        lines.append("| sessions admitted | frames | aggregate fps | per-session fps min..max | p50 ms | p95 ms | p99 ms | "
                     "longest gap s | unexpected errors | expected errors (bad messages answered) | rate_limited | "
                     "failed sessions | refusals |")
        lines.append("|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
        lines.append(f"| {admitted} | {t['frames']} | {t['aggregate_fps']:.2f} | {t['fps_min']:.3f}..{t['fps_max']:.3f} | "
                     f"{fmt(lat['p50_ms'])} | {fmt(lat['p95_ms'])} | {fmt(lat['p99_ms'])} | {t['longest_gap_s']:.2f} | "
                     f"{t.get('unexpected_errors', 0)} | {bad.get('answered', 0)} of {bad.get('sent', 0)} | "
                     f"{t.get('rate_limited', 0)} | {t['failed_sessions']} | {t['refusals']} |")
        lines.append("")
        budget = m["budget_bytes"]
        lines.append(f"GPU budget: at most {m['max_budget_used_bytes'] / 1048576:.1f} of {budget / 1048576:.0f} MiB in use "
                     f"({100 * m['max_budget_use']:.1f}%) in {m['samples']} /metrics samples of apbr-load "
                     f"({m['samples_over_budget']} over the total); {len(budget_used)} samples here, max "
                     f"{fmt(max(budget_used, default=0) / 1048576)} MiB, {over} over.")
        lines.append("")
        if bad.get("by_kind"):
            lines.append(f"Bad messages: {bad['sent']} sent ({args.malformed_rate:g} a second per session), "
                         f"{bad['answered']} answered with the expected code, {bad['followed_by_frame']} followed by a "
                         f"frame of their session, {bad['unanswered_at_end']} still awaited when the run ended.")
            lines.append("")
            lines.append("| kind | sent | answered |")
            lines.append("|---|---:|---:|")
            for kind, count in sorted(bad["by_kind"].items()):
                lines.append(f"| {kind} | {count['sent']} | {count['answered']} |")
            lines.append("")
        texts = t.get("unexpected_texts", [])
        if texts:
            lines.append("First unexpected errors:")
            lines.append("")
            lines.extend(f"- `{text}`" for text in texts[:10])
            lines.append("")

        if t.get("unexpected_errors", 0) > 0:
            failures.append(f"{t['unexpected_errors']} unexpected errors (first: {texts[0] if texts else '?'})")
        if t["failed_sessions"] > 0:
            first = next((s["failure"] for s in report["per_session"] if s["failure"] and not s["refused"]), "")
            failures.append(f"{t['failed_sessions']} sessions failed (first: {first})")
        if t["refusals"] > 0:
            failures.append(f"{t['refusals']} sessions were refused")
        if m["samples_over_budget"] > 0 or over > 0:
            failures.append(f"the GPU budget was exceeded ({m['samples_over_budget']} + {over} samples over it)")
        if bad.get("sent", 0) != bad.get("answered", 0) + bad.get("unanswered_at_end", 0) and not t.get("unexpected_errors"):
            failures.append("bad messages sent, answered and awaited do not add up")
        # A session keeps rendering after bad messages: only those sent after its last frame may
        # lack a frame after them, and that window is at most its longest gap between frames.
        for s in report["per_session"]:
            if s["refused"]:
                continue
            if s["frames"] == 0:
                failures.append(f"session {s['index']} received no frame")
                continue
            lacking = s.get("malformed_sent", 0) - s.get("malformed_followed_by_frame", 0)
            allowed = 2.0 * args.malformed_rate * s["longest_gap_s"] + 3.0
            if lacking > allowed:
                failures.append(f"session {s['index']}: {lacking} bad messages with no frame after them "
                                f"(more than {allowed:.0f}): it stopped rendering")

    lines.append("## Checks")
    lines.append("")
    lines.extend([f"- FAILED: {f}" for f in failures] or ["- passed: the server lived, no unexpected error, every "
                                                          "session kept rendering, the budget held"])
    lines.append("")
    with open(os.path.join(args.dir, "summary.md"), "w") as f:
        f.write("\n".join(lines))

    plot(args.dir, samples)
    print("\n".join(lines))
    return 1 if failures else 0


def plot(directory, samples):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [s for s in samples if s["rss_kib"] is not None]
    t = [s["t_s"] / 60.0 for s in rows]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax.plot(t, [s["rss_kib"] / 1024.0 for s in rows], color="tab:blue", marker=".", label="server RSS")
    used = [(s["t_s"] / 60.0, s["budget_used_bytes"] / 1048576.0) for s in rows if s.get("budget_used_bytes") is not None]
    if used:
        ax.plot([u[0] for u in used], [u[1] for u in used], color="tab:green", linestyle="--", label="GPU budget in use")
    ax.set_xlabel("minutes")
    ax.set_ylabel("MiB")
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    right = ax.twinx()
    sessions = [(s["t_s"] / 60.0, s["sessions"]) for s in rows if s.get("sessions") is not None]
    right.step([x for x, _ in sessions], [y for _, y in sessions], where="post", color="tab:orange", label="sessions")
    right.set_ylabel("sessions")
    right.set_ylim(bottom=0)
    handles = ax.get_legend_handles_labels()[0] + right.get_legend_handles_labels()[0]
    labels = ax.get_legend_handles_labels()[1] + right.get_legend_handles_labels()[1]
    ax.legend(handles, labels, loc="lower right")
    ax.set_title("apbr-server under soak: RSS and sessions")
    fig.tight_layout()
    fig.savefig(os.path.join(directory, "soak.png"), dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
