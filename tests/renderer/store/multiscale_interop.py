#!/usr/bin/python3
"""A generic reader's view of the multiscale store (python3-zarr 2.13, no APBR code).

  multiscale_interop.py check STORE    for every field: read the OME-Zarr (NGFF 0.4) multiscales
                                       metadata of its group, check it against the NGFF 0.4 rules,
                                       open each level by its path, and compare every value of
                                       level l with the box mean of the level-0 voxels it covers
                                       (recomputed here with numpy) and every brick range with the
                                       min/max of those level-0 voxels

Exit status 0 and "OK" on success, 1 with the first differences otherwise.
"""
import sys

import numpy as np
import zarr

AXIS_TYPES = {"space", "time", "channel"}


class Checker:
    def __init__(self):
        self.problems = []

    def expect(self, ok, message):
        if not ok:
            self.problems.append(message)
        return ok

    def finish(self):
        if self.problems:
            print("\n".join(self.problems[:20]))
            sys.exit(1)
        print("OK")


def check_ngff(c, name, ms):
    """The NGFF 0.4 multiscales rules a reader depends on."""
    c.expect(isinstance(ms, list) and len(ms) >= 1, "%s: multiscales is not a non-empty list" % name)
    image = ms[0]
    c.expect(image.get("version") == "0.4", "%s: version %r" % (name, image.get("version")))
    axes = image.get("axes", [])
    c.expect(2 <= len(axes) <= 5, "%s: %d axes" % (name, len(axes)))
    c.expect(len({a["name"] for a in axes}) == len(axes), "%s: axis names repeat" % name)
    types = [a.get("type") for a in axes]
    c.expect(all(t in AXIS_TYPES for t in types), "%s: axis types %s" % (name, types))
    c.expect(2 <= types.count("space") <= 3, "%s: %d space axes" % (name, types.count("space")))
    order = {"time": 0, "channel": 1, "space": 2}
    c.expect([order[t] for t in types] == sorted(order[t] for t in types), "%s: axes not time, channel, space" % name)
    datasets = image.get("datasets", [])
    c.expect(len(datasets) >= 1, "%s: no datasets" % name)
    for d in datasets:
        ts = d.get("coordinateTransformations", [])
        c.expect(len(ts) in (1, 2) and ts[0].get("type") == "scale", "%s/%s: first transformation is not a scale" % (name, d.get("path")))
        c.expect(all(len(t.get(t["type"], [])) == len(axes) for t in ts), "%s/%s: transformation lengths" % (name, d.get("path")))
        if len(ts) == 2:
            c.expect(ts[1].get("type") == "translation", "%s/%s: second transformation is not a translation" % (name, d.get("path")))
    return image


def round_half_away(m):
    return np.sign(m) * np.floor(np.abs(m) + 0.5)


def box_mean(values, valid, n, dtype, missing):
    """Level log2(n) from level 0: the mean of the valid voxels of each n^3 box, as the store rounds it."""
    t, nz, ny, nx = values.shape
    shape = [t] + [-(-d // n) * n for d in (nz, ny, nx)]
    v = np.zeros(shape, dtype=np.float64)
    w = np.zeros(shape, dtype=np.float64)
    v[:, :nz, :ny, :nx] = np.where(valid, values.astype(np.float64), 0.0)
    w[:, :nz, :ny, :nx] = valid
    cz, cy, cx = shape[1] // n, shape[2] // n, shape[3] // n
    sums = v.reshape(t, cz, n, cy, n, cx, n).sum(axis=(2, 4, 6))
    counts = w.reshape(t, cz, n, cy, n, cx, n).sum(axis=(2, 4, 6))
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = sums / counts
    if dtype == np.float32:
        out = mean.astype(np.float32)
        out[counts == 0] = np.nan
        return out
    r = round_half_away(mean)
    if missing is not None:
        hit = (counts > 0) & (r == missing)
        r[hit] = np.where(mean[hit] > r[hit], r[hit] + 1, r[hit] - 1)
        r[counts == 0] = missing
    return r.astype(dtype)


def footprint_ranges(values, valid, n, brick):
    """(t, bz, by, bx, 2): min/max of the valid level-0 voxels under each brick of level log2(n)."""
    t, nz, ny, nx = values.shape
    edge = n * brick
    counts = [-(-(-(-d // n)) // brick) for d in (nz, ny, nx)]
    out = np.full((t, *counts, 2), np.nan, dtype=np.float32)
    for s in range(t):
        for bz in range(counts[0]):
            for by in range(counts[1]):
                for bx in range(counts[2]):
                    sl = (s, slice(bz * edge, (bz + 1) * edge), slice(by * edge, (by + 1) * edge), slice(bx * edge, (bx + 1) * edge))
                    v = values[sl][valid[sl]]
                    if v.size:
                        out[s, bz, by, bx] = [v.min(), v.max()]
    return out


def check(path):
    c = Checker()
    root = zarr.open(path, mode="r")
    meta = root.attrs["apbr"]
    brick = meta["brick_size"]
    spacing = meta["grid"]["spacing"]
    origin = meta["grid"]["origin"]
    for field in meta["fields"]:
        name = field["name"]
        group = root[name]
        image = check_ngff(c, name, group.attrs["multiscales"])
        missing = field.get("missing_value")
        level0 = group[image["datasets"][0]["path"]]
        values = level0[:]
        dtype = values.dtype
        valid = ~np.isnan(values) if dtype == np.float32 else (values != missing if missing is not None else np.ones(values.shape, bool))
        c.expect(len(image["datasets"]) >= 2, "%s: only %d levels" % (name, len(image["datasets"])))
        for level, d in enumerate(image["datasets"]):
            a = group[d["path"]]
            n = 1 << level
            want_shape = (values.shape[0],) + tuple(-(-s // n) for s in values.shape[1:])
            c.expect(a.shape == want_shape, "%s level %d shape %s, expected %s" % (name, level, a.shape, want_shape))
            c.expect(a.chunks == (1, brick, brick, brick), "%s level %d chunks %s" % (name, level, a.chunks))
            scale = d["coordinateTransformations"][0]["scale"]
            want_scale = [1.0] + [n * s for s in reversed(spacing)]
            c.expect(np.allclose(scale, want_scale), "%s level %d scale %s, expected %s" % (name, level, scale, want_scale))
            translation = d["coordinateTransformations"][1]["translation"]
            want_translation = [0.0] + [o + s * (n - 1) / 2 for o, s in zip(reversed(origin), reversed(spacing))]
            c.expect(np.allclose(translation, want_translation), "%s level %d translation %s" % (name, level, translation))
            if a.shape != want_shape:
                continue
            stored = a[:]
            want = box_mean(values, valid, n, dtype, missing)
            same = np.array_equal(stored, want, equal_nan=(dtype == np.float32))
            c.expect(same, "%s level %d: %d values differ from the box mean" % (name, level, int(np.sum(stored != want))))
            ranges = root["brick_range"][name][d["path"]][:]
            c.expect(np.array_equal(ranges, footprint_ranges(values, valid, n, brick), equal_nan=True),
                     "%s level %d: brick ranges differ from the level-0 footprint" % (name, level))
    c.finish()


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "check":
        check(sys.argv[2])
    else:
        print(__doc__)
        sys.exit(2)
