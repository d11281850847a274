#!/usr/bin/python3
"""Tables and plots of the run-time-against-error suite (bench/suite.sh).

Reads the CSV files apbr-bench-error-time wrote into DIR and writes there:
  summary.md                     every table (settings, slopes, bias plateau, Pareto front,
                                 cheapest setting per PSNR target, progressive, scaling, skipping)
  error_time_<scene>_<view>.png  RMSE against median frame time, log-log, one curve per renderer
                                 and setting, with progressive refinement against elapsed time
  error_n_<scene>_<view>.png     RMSE against ensembles (Lr or N), log-log, with the fitted slopes

    plot_suite.py DIR [--check]

--check only validates the CSV files (columns, numbers, at least one row each) and exits 1 naming
the first problem: what the ctest smoke test runs after a --quick suite.
"""
import csv
import math
import os
import sys
from collections import OrderedDict, defaultdict

ERRORS_COLUMNS = ["scene", "view", "renderer", "estimator", "radius_factor", "radius", "ensembles", "size",
                  "first_s", "median_s", "p99_s", "timed_frames", "rmse", "psnr_db", "particles", "particle_cap"]
PROGRESSIVE_COLUMNS = ["scene", "view", "mode", "lr", "frame", "elapsed_s", "frame_s", "method", "ensembles", "rmse",
                       "psnr_db", "refined", "unchanged"]
SCALING_COLUMNS = ["experiment", "renderer", "x_name", "x", "first_s", "median_s", "particles", "note"]
SKIPPING_COLUMNS = ["what", "with_skip", "without_skip", "unit", "saving", "note"]
TARGETS_DB = [30.0, 35.0, 40.0]


def read(path, columns, numeric):
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        if reader.fieldnames != columns:
            raise ValueError(f"{path}: columns {reader.fieldnames}, expected {columns}")
        rows = []
        for n, row in enumerate(reader, start=2):
            for key in numeric:
                text = row[key]
                if text == "":
                    row[key] = None
                    continue
                try:
                    row[key] = float(text)
                except ValueError:
                    raise ValueError(f"{path} line {n}: {key} = '{text}' is not a number")
            rows.append(row)
    if not rows:
        raise ValueError(f"{path}: no rows")
    return rows


def load(folder):
    errors = read(os.path.join(folder, "errors.csv"), ERRORS_COLUMNS,
                  ["ensembles", "size", "first_s", "median_s", "p99_s", "timed_frames", "rmse", "psnr_db"])
    progressive = read(os.path.join(folder, "progressive.csv"), PROGRESSIVE_COLUMNS,
                       ["lr", "frame", "elapsed_s", "frame_s", "ensembles", "rmse", "psnr_db"])
    scaling = read(os.path.join(folder, "scaling.csv"), SCALING_COLUMNS, ["x", "first_s", "median_s"])
    skipping = read(os.path.join(folder, "skipping.csv"), SKIPPING_COLUMNS, ["with_skip", "without_skip"])
    for row in errors:
        for key in ["median_s", "p99_s", "first_s", "rmse"]:
            value = row[key]
            if value is None or not math.isfinite(value) or value < 0:
                raise ValueError(f"errors.csv: {row['scene']} {row['view']} {label(row)}: {key} = {value}")
        if row["renderer"] != "reference" and not (row["rmse"] > 0 or row["psnr_db"] > 60):
            raise ValueError(f"errors.csv: {label(row)} has RMSE {row['rmse']} and PSNR {row['psnr_db']}")
    return errors, progressive, scaling, skipping


def label(row):
    if row["renderer"] == "reference":
        return "reference"
    if row["renderer"] == "opbr":
        return f"O-PBR r x{float(row['radius_factor']):g} Lr {int(row['ensembles'])}"
    return f"I-PBR {row['estimator']} N {int(row['ensembles'])}"


def curve(row):
    if row["renderer"] == "opbr":
        return f"O-PBR r x{float(row['radius_factor']):g}"
    if row["renderer"] == "ipbr":
        return f"I-PBR {row['estimator']}"
    return "reference"


def fit_slope(ns, errors):
    pts = [(math.log(n), math.log(e)) for n, e in zip(ns, errors) if n > 0 and e > 0]
    if len(pts) < 2:
        return float("nan")
    mx = sum(p[0] for p in pts) / len(pts)
    my = sum(p[1] for p in pts) / len(pts)
    sxx = sum((p[0] - mx) ** 2 for p in pts)
    return sum((p[0] - mx) * (p[1] - my) for p in pts) / sxx if sxx > 0 else float("nan")


def fit_plateau(ns, errors):
    """RMSE^2 = b^2 + s^2 / N by least squares in (1/N, RMSE^2), b^2 clamped at 0: the bias b that
    more ensembles cannot remove (O-PBR's opaque-particle approximation) and the variance s^2."""
    xs = [1.0 / n for n in ns]
    ys = [e * e for e in errors]
    if len(xs) < 2:
        return float("nan"), float("nan")
    mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
    sxx = sum((x - mx) ** 2 for x in xs)
    slope = sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sxx if sxx > 0 else 0.0
    b2 = my - slope * mx
    return math.sqrt(max(b2, 0.0)), math.sqrt(max(slope, 0.0))


def pareto(rows):
    """Settings no other setting beats in both median time and RMSE."""
    out, best = [], float("inf")
    for row in sorted(rows, key=lambda r: (r["median_s"], r["rmse"])):
        if row["rmse"] < best:
            out.append(row)
            best = row["rmse"]
    return out


def fmt_psnr(value):
    return "inf" if value is None or math.isinf(value) else f"{value:.2f}"


def summary(folder, errors, progressive, scaling, skipping):
    lines = []
    meta_path = os.path.join(folder, "meta.txt")
    if os.path.exists(meta_path):
        lines += ["Run: " + "; ".join(l.strip() for l in open(meta_path) if l.strip()), ""]
    scenes_path = os.path.join(folder, "scenes.txt")
    if os.path.exists(scenes_path):
        lines += ["Scenes: " + "; ".join(l.strip() for l in open(scenes_path) if l.strip()), ""]
    groups = OrderedDict()
    for row in errors:
        groups.setdefault((row["scene"], row["view"]), []).append(row)

    lines += ["### Settings: frame time and error against the CPU reference", "",
              "| scene | view | setting | first s | median s | p99 s | frames | RMSE | PSNR dB | particles |",
              "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for (scene, view), rows in groups.items():
        for r in rows:
            lines.append(f"| {scene} | {view} | {label(r)} | {r['first_s']:.3f} | {r['median_s']:.3f} | {r['p99_s']:.3f} | "
                         f"{int(r['timed_frames'])} | {r['rmse']:.4f} | {fmt_psnr(r['psnr_db'])} | {r['particles'] or ''} |")
    lines.append("")

    lines += ["### Fitted slope of log(RMSE) against log(N), and the O-PBR bias plateau", "",
              "Unbiased Monte Carlo falls as N^-0.5. The plateau b is the fit RMSE^2 = b^2 + s^2/N: "
              "what more ensembles cannot remove.", "",
              "| scene | view | curve | N range | slope | plateau b | plateau PSNR dB | s (one ensemble) |",
              "| --- | --- | --- | --- | ---: | ---: | ---: | ---: |"]
    curves = OrderedDict()
    for (scene, view), rows in groups.items():
        per = OrderedDict()
        for r in rows:
            if r["renderer"] != "reference":
                per.setdefault(curve(r), []).append(r)
        curves[(scene, view)] = per
        for name, rs in per.items():
            ns = [r["ensembles"] for r in rs]
            es = [r["rmse"] for r in rs]
            slope = fit_slope(ns, es)
            b, s = fit_plateau(ns, es)
            bdb = "inf" if not b > 0 else f"{-20 * math.log10(b):.1f}"
            lines.append(f"| {scene} | {view} | {name} | {int(min(ns))}..{int(max(ns))} | {slope:.3f} | {b:.4f} | {bdb} | {s:.4f} |")
    lines.append("")

    lines += ["### Pareto front (median frame time against RMSE)", "",
              "| scene | view | front, fastest first: setting (median s, PSNR dB) |", "| --- | --- | --- |"]
    for (scene, view), rows in groups.items():
        front = pareto([r for r in rows if r["renderer"] != "reference"])
        lines.append(f"| {scene} | {view} | " +
                     "; ".join(f"{label(r)} ({r['median_s']:.3f}, {fmt_psnr(r['psnr_db'])})" for r in front) + " |")
    lines.append("")

    lines += ["### Cheapest setting reaching each PSNR (by median frame time)", "",
              "| scene | view | reference s | " + " | ".join(f"{t:.0f} dB" for t in TARGETS_DB) + " |",
              "| --- | --- | ---: | " + " | ".join("---" for _ in TARGETS_DB) + " |"]
    for (scene, view), rows in groups.items():
        ref = [r for r in rows if r["renderer"] == "reference"]
        cells = []
        for target in TARGETS_DB:
            ok = [r for r in rows if r["renderer"] != "reference" and r["psnr_db"] is not None and r["psnr_db"] >= target]
            if ok:
                r = min(ok, key=lambda r: r["median_s"])
                cells.append(f"{label(r)} ({r['median_s']:.3f} s)")
            else:
                cells.append("none measured")
        lines.append(f"| {scene} | {view} | {ref[0]['median_s']:.3f} | " + " | ".join(cells) + " |" if ref else "")
    lines.append("")

    lines += ["### Progressive refinement, still camera (AdaptiveRenderer)", "",
              "| scene | view | mode | Lr | frames | ensembles | elapsed s | final PSNR dB | " +
              " | ".join(f"s to {t:.0f} dB" for t in TARGETS_DB) + " |",
              "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | " + " | ".join("---:" for _ in TARGETS_DB) + " |"]
    runs = OrderedDict()
    for row in progressive:
        runs.setdefault((row["scene"], row["view"], row["mode"]), []).append(row)
    for (scene, view, mode), rs in runs.items():
        reach = []
        for target in TARGETS_DB:
            hit = [r for r in rs if r["psnr_db"] is not None and r["psnr_db"] >= target]
            reach.append(f"{hit[0]['elapsed_s']:.2f}" if hit else "-")
        last = rs[-1]
        lines.append(f"| {scene} | {view} | {mode} | {int(last['lr'])} | {len(rs)} | {int(last['ensembles'])} | {last['elapsed_s']:.2f} | "
                     f"{fmt_psnr(last['psnr_db'])} | " + " | ".join(reach) + " |")
    lines.append("")

    lines += ["### Scaling: fitted exponents (time ~ x^k, least squares on log-log)", "",
              "| experiment | renderer | x | range | k (median frame) | k (first frame) | note |",
              "| --- | --- | --- | --- | ---: | ---: | --- |"]
    experiments = OrderedDict()
    for row in scaling:
        experiments.setdefault((row["experiment"], row["renderer"], row["x_name"]), []).append(row)
    for (experiment, renderer, x), rs in experiments.items():
        xs = [r["x"] for r in rs]
        k = fit_slope(xs, [r["median_s"] for r in rs])
        kf = fit_slope(xs, [r["first_s"] for r in rs])
        lines.append(f"| {experiment} | {renderer} | {x} | {min(xs):g}..{max(xs):g} | {k:.2f} | {kf:.2f} | {rs[0]['note']} |")
    lines.append("")

    lines += ["### Skipping: what each skip saves", "",
              "| what | with | without | unit | saving | note |", "| --- | ---: | ---: | --- | ---: | --- |"]
    for r in skipping:
        saving = r["saving"]
        saving_text = f"{100 * float(saving):.1f}%" if saving not in ("", "nan") else ""
        lines.append(f"| {r['what']} | {r['with_skip']:.4g} | {r['without_skip']:.4g} | {r['unit']} | {saving_text} | {r['note']} |")
    idle_path = os.path.join(folder, "idle_server.txt")
    if os.path.exists(idle_path):
        lines += ["", "Idle session: " + open(idle_path).read().strip()]
    lines.append("")
    return "\n".join(lines), groups, curves, runs


def plots(folder, groups, curves, runs):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    for (scene, view), rows in groups.items():
        fig, (ax, axp) = plt.subplots(1, 2, figsize=(13, 5.5))
        for name, rs in curves[(scene, view)].items():
            pts = [(r["median_s"], r["rmse"]) for r in rs if r["rmse"] > 0]
            if pts:
                ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=name, markersize=4)
        ref = [r for r in rows if r["renderer"] == "reference"]
        if ref:
            ax.axvline(ref[0]["median_s"], color="k", linestyle=":", label="CPU reference frame")
        front = pareto([r for r in rows if r["renderer"] != "reference" and r["rmse"] > 0])
        ax.plot([r["median_s"] for r in front], [r["rmse"] for r in front], "k--", linewidth=0.8, label="Pareto front")
        fastest = min(r["median_s"] for r in rows)
        for target in TARGETS_DB:
            ax.axhline(10 ** (-target / 20), color="grey", linewidth=0.5)
            ax.text(fastest, 10 ** (-target / 20), f" {target:.0f} dB", fontsize=7, va="bottom", color="grey")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("median frame time (s)")
        ax.set_ylabel("RMSE against the CPU reference")
        ax.set_title(f"{scene}, {view} view: error against frame time")
        ax.legend(fontsize=7)
        ax.grid(True, which="both", linewidth=0.3)
        for (s, v, mode), rs in runs.items():
            if (s, v) != (scene, view):
                continue
            pts = [(r["elapsed_s"], r["rmse"]) for r in rs if r["rmse"] > 0 and r["elapsed_s"] > 0]
            if pts:
                axp.plot([p[0] for p in pts], [p[1] for p in pts], ".-", label=f"mode {mode}")
        axp.set_xscale("log")
        axp.set_yscale("log")
        axp.set_xlabel("elapsed time while still (s)")
        axp.set_ylabel("RMSE")
        axp.set_title("progressive refinement (AdaptiveRenderer)")
        axp.legend(fontsize=7)
        axp.grid(True, which="both", linewidth=0.3)
        fig.tight_layout()
        path = os.path.join(folder, f"error_time_{scene}_{view}.png")
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)

        fig, ax = plt.subplots(figsize=(6.5, 5))
        for name, rs in curves[(scene, view)].items():
            ns = [r["ensembles"] for r in rs if r["rmse"] > 0]
            es = [r["rmse"] for r in rs if r["rmse"] > 0]
            if ns:
                ax.plot(ns, es, "o-", markersize=4, label=f"{name} (slope {fit_slope(ns, es):.2f})")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("ensembles (Lr or N)")
        ax.set_ylabel("RMSE")
        ax.set_title(f"{scene}, {view} view: error against ensembles")
        ax.legend(fontsize=7)
        ax.grid(True, which="both", linewidth=0.3)
        fig.tight_layout()
        path = os.path.join(folder, f"error_n_{scene}_{view}.png")
        fig.savefig(path, dpi=100)
        plt.close(fig)
        written.append(path)
    return written


def main(argv):
    if len(argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    folder = argv[1]
    try:
        data = load(folder)
    except (OSError, ValueError, KeyError) as e:
        print(f"plot_suite.py: {e}", file=sys.stderr)
        return 1
    if "--check" in argv[2:]:
        print(f"plot_suite.py: {folder}: CSV files well-formed")
        return 0
    text, groups, curves, runs = summary(folder, *data)
    with open(os.path.join(folder, "summary.md"), "w") as f:
        f.write(text + "\n")
    written = plots(folder, groups, curves, runs)
    print(text)
    print(f"Markdown: {os.path.join(folder, 'summary.md')}")
    print("Plots: " + ", ".join(written))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
