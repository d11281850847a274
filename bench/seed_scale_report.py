#!/usr/bin/python3
"""Helper of bench/seed_scale.sh (issue 15, item 4).

  seed_scale_report.py script --store S --out F --phases-out M --timeout T PHASE.json...
      one client script of the phases' commands in order (viewport 512x512), and M, the command
      index range of each phase
  seed_scale_report.py views --store S --out DIR
      the camera JSON of each view whose level-0 error is measured, as apbr-client's zoom and
      orbit commands make them from the camera the server opens with (renderer::frameBox)
  seed_scale_report.py report --store S --run DIR [--run DIR] --errors DIR --out summary.md ...
      the per-phase tables and the issue's targets
"""
import argparse
import csv
import json
import math
import os
import re
import statistics
import sys

PHASE_NAMES = {"1-zoomed-out": "zoomed out", "2-zoom": "zoom into the middle", "3-orbit": "orbit",
               "4-play": "playback", "5-tf": "TF change"}
FIELDS = ("rbc", "platelet")
HOST_CACHE_MIB = 2048
SESSION_BUDGET_MIB = 1024  # the measured session's; the server's total is twice it (seed_scale.sh)


def store_grid(store):
    attrs = json.load(open(os.path.join(store, ".zattrs")))["apbr"]
    grid = attrs["grid"]
    return grid, [f["name"] for f in attrs["fields"]]


# ---------------------------------------------------------------------------------------------
# script

def cmd_script(a):
    commands, phases = [], []
    for path in a.phases:
        phase = json.load(open(path))
        name = os.path.splitext(os.path.basename(path))[0]
        first = len(commands)
        commands.extend(phase["commands"])
        phases.append({"phase": name, "first": first, "last": len(commands) - 1})
    script = {"viewport": {"width": 512, "height": 512}, "frame_timeout_seconds": a.timeout,
              "still_quiet_seconds": 5, "commands": commands}
    json.dump(script, open(a.out, "w"), indent=1)
    json.dump(phases, open(a.phases_out, "w"), indent=1)


# ---------------------------------------------------------------------------------------------
# views: renderer::frameBox, then apbr-client's zoom and orbit (tools/client-common/src/script.cpp)

def sub(u, v):
    return [x - y for x, y in zip(u, v)]


def add(u, v):
    return [x + y for x, y in zip(u, v)]


def mul(u, s):
    return [x * s for x in u]


def norm(u):
    return math.sqrt(sum(x * x for x in u))


def rotate(v, axis, angle):  # Rodrigues, axis a unit vector
    c, s = math.cos(angle), math.sin(angle)
    k = axis
    cross = [k[1] * v[2] - k[2] * v[1], k[2] * v[0] - k[0] * v[2], k[0] * v[1] - k[1] * v[0]]
    dot = sum(x * y for x, y in zip(k, v))
    return [v[i] * c + cross[i] * s + k[i] * dot * (1 - c) for i in range(3)]


def opened_camera(store):
    grid, _ = store_grid(store)
    origin, spacing, dims = grid["origin"], grid["spacing"], grid["dims"]
    lo = [origin[i] - 0.5 * spacing[i] for i in range(3)]
    hi = [origin[i] + (dims[i] - 0.5) * spacing[i] for i in range(3)]
    centre = mul(add(lo, hi), 0.5)
    radius = 0.5 * norm(sub(hi, lo))
    fov = 30.0
    distance = 1.05 * radius / math.sin(math.radians(fov) * 0.5)  # aspect 1
    d = [0.6, 0.5, 1.0]
    d = mul(d, 1 / norm(d))
    return {"eye": add(centre, mul(d, distance)), "target": centre, "up": [0.0, 1.0, 0.0],
            "projection": "perspective", "fov_y_deg": fov, "near": 0.5 * (distance - radius),
            "far": 2.0 * (distance + radius)}


def zoomed(cam, scale):
    c = dict(cam)
    offset = sub(cam["eye"], cam["target"])
    c["eye"] = add(cam["target"], mul(offset, scale))
    c["far"] = cam["far"] * max(1.0, scale)
    c["near"] = min(cam["near"], 0.5 * norm(offset) * scale)
    return c


def orbited(cam, degrees):
    c = dict(cam)
    offset = sub(cam["eye"], cam["target"])
    axis = mul(cam["up"], 1 / norm(cam["up"]))
    c["eye"] = add(cam["target"], rotate(offset, axis, math.radians(degrees)))
    return c


def phase_command(name, index):
    return json.load(open(os.path.join(os.path.dirname(os.path.abspath(__file__)), "seed-scale", name + ".json")))[
        "commands"][index]


def cmd_views(a):
    os.makedirs(a.out, exist_ok=True)
    cam = opened_camera(a.store)
    zoom = phase_command("2-zoom", 0)
    orbit = phase_command("3-orbit", 0)
    views = {
        # name: camera, TFs (None: the server's default), phase it stands for
        "zoomed-out": (cam, None, "1-zoomed-out"),
        "zoom": (zoomed(cam, zoom["to"]), None, "2-zoom"),
        "orbit-90": (orbited(cam, orbit["degrees"] / 4), None, "3-orbit"),
        "tf": (cam, ["rbc", "platelet"], "5-tf"),
    }
    listing = []
    for name, (camera, tfs, phase) in views.items():
        path = os.path.join(a.out, name + ".camera.json")
        json.dump(camera, open(path, "w"))
        listing.append({"view": name, "camera": path, "tf": tfs, "phase": phase})
        print(f"{name} {path} {' '.join(tfs) if tfs else '-'}")
    json.dump(listing, open(os.path.join(a.out, "views.json"), "w"), indent=1)


# ---------------------------------------------------------------------------------------------
# report

def read_csv(path):
    if not os.path.exists(path):
        return []
    with open(path) as f:
        return list(csv.DictReader(f))


def num(v, default=None):
    try:
        return float(v)
    except (TypeError, ValueError):
        return default


def level_bytes(store, field, level, step):
    """Bytes on disk of one field's bricks at one level and step (what a cold read of it costs)."""
    folder = os.path.join(store, field, str(level))
    total = 0
    prefix = f"{step}."
    try:
        for name in os.listdir(folder):
            if name.startswith(prefix):
                total += os.path.getsize(os.path.join(folder, name))
    except FileNotFoundError:
        pass
    return total


def parse_level(log):
    if not os.path.exists(log):
        return None
    m = re.search(r"level of detail (\d+) of 0\.\.(\d+)", open(log).read())
    return int(m.group(1)) if m else 0


def compare_psnr(path):
    try:
        return json.load(open(path)).get("psnr_db")
    except (OSError, ValueError):
        return None


def fmt(v, spec=".2f", none="-"):
    return none if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


def mib(b):
    return None if b is None else b / 1048576.0


def run_report(run, store, steps, errors, views, lod_on):
    """One setting: the phases' sessions (RUN/NAME/{frames/frames.csv,run.json}) and the samples."""
    meta = json.load(open(os.path.join(run, "run.json")))
    samples = read_csv(os.path.join(run, "samples.csv"))
    clock = int(meta.get("clk_tck", 100))
    _, fields = store_grid(store)
    intervals = []
    for name in meta["phases"]:
        pdir = os.path.join(run, name)
        session = json.load(open(os.path.join(pdir, "run.json")))
        frames = read_csv(os.path.join(pdir, "frames", "frames.csv"))
        for row in frames:
            row["_t"] = num(row["time_s"], 0.0)
            row["_cmd"] = int(row["command"]) if row["command"] not in ("", None) else -1
        first = name == meta["phases"][0]
        # The first phase's session opens the cold dataset: its open frames are the phase. Later
        # sessions open a dataset the keeper holds: their open frames show the opened view
        # before the phase's commands begin, and are left out.
        rows = frames if first else [r for r in frames if r["_cmd"] >= 0]
        opened = [r["_t"] for r in frames if r["_cmd"] < 0]
        t0 = 0.0 if first or not opened else max(opened)
        t1 = max((r["_t"] for r in rows), default=None)
        p = {"phase": name, "first": 0, "epoch": session["client_start_epoch"], "wall": session["wall_s"],
             "rc": session["client_rc"], "error": session.get("client_error", "")}
        intervals.append((p, rows, t0, t1))

    def samples_in(p, t0, t1):
        out = []
        for s in samples:
            t = num(s["epoch"]) - p["epoch"]
            if t0 - 0.5 <= t <= t1 + 0.5:
                out.append(s)
        return out

    levels = {}  # the levels each view needs, from apbr render --lod on of that view
    if lod_on:
        for v in views:
            levels[v["phase"]] = parse_level(os.path.join(errors, v["view"] + ".lod.log"))
        opbr_level = parse_level(os.path.join(errors, "zoomed-out.opbr.log"))
    else:
        opbr_level = 0
    needed_so_far = set()
    table = []
    for p, rows, t0, t1 in intervals:
        name = p["phase"]
        row = {"phase": PHASE_NAMES.get(name, name), "frames": len(rows)}
        if p["rc"]:
            row["error"] = p["error"]
        if not rows or t1 is None:
            row["note"] = "no frame: " + (p["error"] or "-")
            table.append(row)
            continue
        lat = [num(r["latency_ms"]) for r in rows if num(r["latency_ms"]) is not None]
        rms = [num(r["render_ms"]) for r in rows if num(r["render_ms"]) is not None]
        row["first_ms"] = lat[0] if lat else None
        full = [r for r in rows if int(r["width"]) >= 512]
        row["first_full_s"] = (full[0]["_t"] - t0) if full else None
        row["render_p50"] = statistics.median(rms) if rms else None
        row["render_max"] = max(rms) if rms else None
        row["wall_s"] = t1 - t0
        row["renderers"] = "/".join(sorted({r["renderer"] for r in rows}))
        ss = samples_in(p, t0, t1 if not p["rc"] else p["wall"])
        if ss:
            rss = [num(s["rss_kib"], 0) / 1024 for s in ss]
            row["rss_max"] = max(rss)
            row["rss_samples"] = len(rss)
            used = [num(s["budget_used_bytes"], 0) for s in ss]
            total = [num(s["budget_bytes"], 0) for s in ss]
            row["budget_max"] = max(used)
            row["budget_total"] = SESSION_BUDGET_MIB * 1048576.0  # the session's; used: the server's total
            row["cache_max"] = max(num(s["brick_cache_bytes"], 0) for s in ss)
            row["read"] = num(ss[-1]["rchar"], 0) - num(ss[0]["rchar"], 0)
            row["cpu_s"] = (num(ss[-1]["cpu_ticks"], 0) - num(ss[0]["cpu_ticks"], 0)) / clock
        # What the chosen levels need: every field's bricks at the level of the phase's view, for
        # the steps the phase shows, not counted by an earlier phase (the whole level: an upper
        # bound for a zoomed view, which sees part of it).
        shown = sorted({int(r["step"]) for r in rows})
        if name == "4-play":
            keys = {(f, opbr_level, s) for f in fields for s in shown}
            lv = levels.get("1-zoomed-out", 0) if lod_on else 0
            keys |= {(f, lv, 0) for f in fields}
            row["levels"] = f"O-PBR {opbr_level}" + (f", I-PBR {lv}" if lod_on else "")
        else:
            lv = levels.get(name, 0) if lod_on else 0
            if not lod_on or "opbr" in row["renderers"]:
                keys = {(f, lv, s) for f in fields for s in shown} | {(f, opbr_level, s) for f in fields for s in shown}
                row["levels"] = f"{lv}" if lv == opbr_level else f"I-PBR {lv}, O-PBR {opbr_level}"
            else:
                keys = {(f, lv, s) for f in fields for s in shown}
                row["levels"] = str(lv)
        new = keys - needed_so_far
        needed_so_far |= keys
        row["need"] = sum(level_bytes(store, *k) for k in new)
        row["steps"] = ",".join(map(str, shown))
        if name == "4-play":
            row.update(playback(rows, p["first"], steps, phase_command("4-play", 0).get("rate", 10)))
        table.append(row)
    return table, meta


def playback(rows, first, steps, rate):
    """Steps per second once every step has been shown once, and whether each playing frame shows
    one of the last two steps the clock asked for (the due step and the one before). The playing
    frames are those of the phase's first two commands (time {play: true}, then the wait: the
    client numbers them all with the time command's index)."""
    play = [r for r in rows if r["_cmd"] in (first, first + 1)]
    if not play:
        return {}
    t_start = play[0]["_t"] - num(play[0]["latency_ms"], 0.0) / 1000.0
    seen, first_pass_end = set(), None
    for r in play:
        seen.add(int(r["step"]))
        if len(seen) == steps and first_pass_end is None:
            first_pass_end = r["_t"]
    out = {"first_pass_s": None if first_pass_end is None else first_pass_end - t_start}
    if first_pass_end is not None:
        after = [r for r in play if r["_t"] > first_pass_end]
        changes = sum(1 for a, b in zip(after, after[1:]) if a["step"] != b["step"])
        span = after[-1]["_t"] - after[0]["_t"] if len(after) > 1 else 0.0
        out["steps_per_s"] = changes / span if span > 0 else None
        lag_ok = 0
        for r in after:
            due = int(math.floor((r["_t"] - t_start) * rate)) % steps
            lag = (due - int(r["step"])) % steps
            lag_ok += lag in (0, 1)
        out["lag_ok"] = f"{lag_ok}/{len(after)}"
        out["lag_all"] = bool(after) and lag_ok == len(after)
    return out


def cmd_report(a):
    views = json.load(open(os.path.join(a.errors, "views.json"))) if a.errors and os.path.exists(
        os.path.join(a.errors, "views.json")) else []
    out = []
    w = out.append
    w(f"machine: {a.host}; load average at start {a.load_start}, at end {a.load_end}; "
      f"dims {a.dims}, {a.steps} steps; store {a.store_bytes / 1e9:.2f} GB on disk")
    w("")
    verdicts = {}
    for run in a.run:
        if not run:
            continue
        meta = json.load(open(os.path.join(run, "run.json")))
        lod_on = meta["lod"] == "on"
        table, meta = run_report(run, a.store, a.steps, a.errors, views, lod_on)
        w(f"### `--lod {meta['lod']}`: {meta['command']}")
        w("")
        w(f"server CPU {meta.get('server_cpu_s', 0):.0f} s over {meta.get('wall_s', 0):.0f} s wall; the keeper session "
          + ("held to the end" if meta.get("keeper_alive") else f"ended early ({meta.get('keeper_error') or '-'})"))
        w("")
        w("| phase | frames | renderer | levels | first frame ms | first 512x512 frame s (from phase start) | render ms p50 / max | "
          "phase wall s | server CPU s | read from disk MB | chosen levels need MB | read / need | "
          "RSS max MiB (samples) | budget used max / session budget MiB |")
        w("|---|---:|---|---|---:|---:|---|---:|---:|---:|---:|---:|---:|---|")
        for r in table:
            if "note" in r:
                w(f"| {r['phase']} | {r['frames']} | - | - | - | - | - | - | - | - | - | - | - | {r['note']} |")
                continue
            ratio = r["read"] / r["need"] if r.get("need") and r.get("read") is not None else None
            w(f"| {r['phase']} | {r['frames']} | {r['renderers']} | {r['levels']} | {fmt(r['first_ms'], '.0f')} | "
              f"{fmt(r['first_full_s'])} | {fmt(r['render_p50'], '.0f')} / {fmt(r['render_max'], '.0f')} | "
              f"{fmt(r['wall_s'], '.1f')} | {fmt(r.get('cpu_s'), '.1f')} | {fmt((r.get('read') or 0) / 1e6, '.0f')} | "
              f"{fmt(r['need'] / 1e6, '.0f')} | {fmt(ratio)} | {fmt(r.get('rss_max'), '.0f')} ({r.get('rss_samples', 0)}) | "
              f"{fmt(mib(r.get('budget_max')), '.0f')} / {fmt(mib(r.get('budget_total')), '.0f')} |")
        for r in table:
            if r.get("error"):
                w("")
                w(f"{r['phase']}: the session ended with `{r['error']}`")
        play = [r for r in table if r["phase"] == "playback" and "note" not in r]
        if play:
            p = play[0]
            w("")
            w(f"playback: first pass over the {a.steps} steps {fmt(p.get('first_pass_s'))} s; after it "
              f"{fmt(p.get('steps_per_s'))} steps/s shown; frames showing one of the last two steps due: "
              f"{p.get('lag_ok', '-')}")
        w("")
        verdicts[meta["lod"]] = table

    if views:
        w("### Error against the level-0 render of the same view (apbr render, CPU back end, 512x512)")
        w("")
        w(f"Reference: level 0, expected estimator, N {a.ensembles}. PSNR in dB of the level-0 stochastic "
          f"frame (its own noise) and of the LOD stochastic frame, both N {a.ensembles}, seed 1; target: "
          f"LOD >= level 0 - 1 dB.")
        w("")
        w("| view | LOD level | level-0 stochastic PSNR | LOD stochastic PSNR | difference dB | met | "
          "level-0 render s | LOD render s |")
        w("|---|---:|---:|---:|---:|---|---:|---:|")
        err_ok = []
        for v in views:
            base = os.path.join(a.errors, v["view"])
            p0 = compare_psnr(base + ".l0.cmp.json")
            pl = compare_psnr(base + ".lod.cmp.json")
            lv = parse_level(base + ".lod.log")
            t0 = render_seconds(base + ".l0.log")
            tl = render_seconds(base + ".lod.log")
            diff = None if p0 is None or pl is None else pl - p0
            ok = None if diff is None else diff >= -1.0
            err_ok.append(ok)
            w(f"| {v['view']} | {fmt(lv, 'd')} | {fmt(p0)} | {fmt(pl)} | {fmt(diff)} | "
              f"{'-' if ok is None else ('met' if ok else 'not met')} | {fmt(t0, '.1f')} | {fmt(tl, '.1f')} |")
        w("")
        verdicts["_error"] = err_ok
    w("### Targets (issue 15)")
    w("")
    w(targets(verdicts, a))
    open(a.out, "w").write("\n".join(out) + "\n")
    print("\n".join(out))


def render_seconds(log):
    if not os.path.exists(log):
        return None
    m = re.search(r": ([0-9.]+) s \(", open(log).read())
    return float(m.group(1)) if m else None


def targets(verdicts, a):
    lines = []
    on = verdicts.get("on")
    limit = HOST_CACHE_MIB + 512

    def verdict(ok):
        return "-" if ok is None else ("met" if ok else "NOT met")

    for mode in ("on", "off"):
        table = verdicts.get(mode)
        if not table:
            continue
        rows = [r for r in table if "note" not in r]
        zo = next((r for r in rows if r["phase"] == "zoomed out"), None)
        first = zo.get("first_full_s") if zo else None
        lines.append(f"- `--lod {mode}`: zoomed-out first 512x512 frame from a cold cache {fmt(first)} s "
                     f"(first frame at half size {fmt(zo.get('first_ms') / 1000 if zo and zo.get('first_ms') else None)} s): "
                     f"{verdict(None if first is None else first <= 2.0)} (<= 2 s)")
        read = sum(r.get("read") or 0 for r in rows)
        need = sum(r.get("need") or 0 for r in rows)
        lines.append(f"- `--lod {mode}`: read from disk {read / 1e6:.0f} MB against {need / 1e6:.0f} MB the chosen "
                     f"levels need ({read / need if need else float('nan'):.2f}x): {verdict(read <= 2 * need if need else None)} (<= 2x)")
        rss = max((r.get("rss_max") or 0 for r in rows), default=0)
        lines.append(f"- `--lod {mode}`: RSS max {rss:.0f} MiB against {limit} MiB: {verdict(rss <= limit)}")
        over = [r for r in rows if r.get("budget_max") is not None and r["budget_max"] > r["budget_total"]]
        bmax = max((r.get("budget_max") or 0 for r in rows), default=0)
        lines.append(f"- `--lod {mode}`: budget max {bmax / 1048576:.0f} MiB of "
                     f"{max((r.get('budget_total') or 0 for r in rows), default=0) / 1048576:.0f}: {verdict(not over)}")
        play = next((r for r in rows if r["phase"] == "playback"), None)
        if play:
            sps = play.get("steps_per_s")
            lines.append(f"- `--lod {mode}`: playback {fmt(sps)} steps/s after the first pass, last-two rule "
                         f"{play.get('lag_ok', '-')}: {verdict(None if sps is None else (sps >= 5 and play.get('lag_all')))}")
    err = verdicts.get("_error")
    if err:
        lines.append(f"- error within 1 dB of level 0's own noise: {sum(1 for e in err if e)}/{len(err)} views met")
    return "\n".join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    subs = parser.add_subparsers(dest="cmd", required=True)
    s = subs.add_parser("script")
    s.add_argument("--out", required=True)
    s.add_argument("--phases-out", required=True)
    s.add_argument("--timeout", type=float, default=600)
    s.add_argument("phases", nargs="+")
    v = subs.add_parser("views")
    v.add_argument("--store", required=True)
    v.add_argument("--out", required=True)
    r = subs.add_parser("report")
    r.add_argument("--store", required=True)
    r.add_argument("--run", action="append", required=True)
    r.add_argument("--errors", default="")
    r.add_argument("--out", required=True)
    r.add_argument("--steps", type=int, required=True)
    r.add_argument("--dims", required=True)
    r.add_argument("--ensembles", type=int, default=16)
    r.add_argument("--host", default="")
    r.add_argument("--load-start", default="")
    r.add_argument("--load-end", default="")
    r.add_argument("--store-bytes", type=float, default=0)
    a = parser.parse_args()
    {"script": cmd_script, "views": cmd_views, "report": cmd_report}[a.cmd](a)


if __name__ == "__main__":
    sys.exit(main())
