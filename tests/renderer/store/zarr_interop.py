#!/usr/bin/python3
"""Interoperability peer for the store tests, run with Debian's python3 (python3-zarr 2.13).

  zarr_interop.py check STORE          open a store our writer made with zarr.open and compare
                                       every value, the brick ranges and the mesh with the pattern
  zarr_interop.py write STORE X Y Z T B  write a store in our layout before levels (one array a
                                       field) with zarr's own API

The pattern is the one in store_test_util.hpp (patternBits / patternValue / patternInfo); the two
must change together. Exit status 0 and "OK" on success, 1 with the first differences otherwise.
"""
import math
import sys

import numcodecs
import numpy as np
import zarr

MASK = (1 << 64) - 1
FIELDS = [  # name, numpy dtype, missing value (None: NaN for float, nothing for integers), units
    ("u8", "|u1", 7, ""),
    ("u16", "<u2", None, "counts"),
    ("i16", "<i2", -32768, ""),
    ("f32", "<f4", None, "m/s"),
]


def u64(v):
    return np.uint64(v & MASK)


def pattern(field_index, dtype, missing, shape, brick):
    """The field's values over all steps, shape (t, z, y, x), as store_test_util.hpp computes them."""
    t, z, y, x = np.meshgrid(*[np.arange(n, dtype=np.uint64) for n in shape], indexing="ij")
    _, nz, ny, nx = shape
    linear = ((t * u64(nz) + z) * u64(ny) + y) * u64(nx) + x
    h = linear * u64(0x9E3779B97F4A7C15) + u64((field_index + 1) * 0xD1B54A32D192ED03)
    h ^= h >> u64(29)
    h *= u64(0xBF58476D1CE4E5B9)
    h ^= h >> u64(32)
    if dtype == "|u1":
        values = (h >> u64(56)).astype(np.uint8)
    elif dtype == "<u2":
        values = (h >> u64(48)).astype(np.uint16)
    elif dtype == "<i2":
        values = (h >> u64(48)).astype(np.uint16).view(np.int16)
    else:
        values = (((h >> u64(40)).astype(np.int64) - 8388608).astype(np.float64) / 1024.0).astype(np.float32)
        values[(h & u64(31)) == 0] = np.nan
    marker = np.nan if dtype == "<f4" else missing
    if marker is not None:  # step 0, brick (1, 0, 0): all missing
        values[0, :brick, :brick, brick:2 * brick] = marker
    return values


def valid_mask(values, dtype, missing):
    if dtype == "<f4":
        return ~np.isnan(values)
    if missing is None:
        return np.ones(values.shape, dtype=bool)
    return values != missing


def brick_ranges(values, dtype, missing, brick):
    """(t, bz, by, bx, 2) float32 min/max over valid voxels; NaN where a brick has none."""
    steps, nz, ny, nx = values.shape
    counts = [(n + brick - 1) // brick for n in (nz, ny, nx)]
    out = np.full((steps, *counts, 2), np.nan, dtype=np.float32)
    valid = valid_mask(values, dtype, missing)
    for t in range(steps):
        for bz in range(counts[0]):
            for by in range(counts[1]):
                for bx in range(counts[2]):
                    sl = (t, slice(bz * brick, (bz + 1) * brick), slice(by * brick, (by + 1) * brick),
                          slice(bx * brick, (bx + 1) * brick))
                    v = values[sl][valid[sl]]
                    if v.size:
                        out[t, bz, by, bx] = [v.min(), v.max()]
    return out


def mesh_arrays(n):
    """The deterministic mesh both sides build: n vertices, n - 2 triangles."""
    i = np.arange(n, dtype=np.float32)
    vertices = np.stack([i * 0.5, -i, i * i / 7.0], axis=1).astype(np.float32)
    triangles = np.stack([np.arange(n - 2), np.arange(1, n - 1), np.arange(2, n)], axis=1).astype(np.uint32)
    return vertices, triangles


class Checker:
    def __init__(self):
        self.problems = []

    def expect(self, ok, message):
        if not ok:
            self.problems.append(message)

    def finish(self):
        if self.problems:
            print("\n".join(self.problems[:20]))
            sys.exit(1)
        print("OK")


def check(path):
    c = Checker()
    root = zarr.open(path, mode="r")
    meta = root.attrs["apbr"]
    c.expect(meta["format"] == "apbr-dataset", "format is %r" % meta.get("format"))
    nx, ny, nz = meta["grid"]["dims"]
    brick = meta["brick_size"]
    steps = len(meta["time_values"])
    names = [f["name"] for f in meta["fields"]]
    for index, (name, dtype, missing, units) in enumerate(FIELDS):
        if name not in names:
            continue
        field = meta["fields"][names.index(name)]
        a = root[name]["0"]  # level 0 of the field's multiscales image
        c.expect(a.shape == (steps, nz, ny, nx), "%s shape %s" % (name, a.shape))
        c.expect(a.chunks == (1, brick, brick, brick), "%s chunks %s" % (name, a.chunks))
        c.expect(a.dtype == np.dtype(dtype), "%s dtype %s" % (name, a.dtype))
        c.expect(a.order == "C", "%s order %s" % (name, a.order))
        expected = pattern(index, dtype, missing, a.shape, brick)
        stored = a[:]
        same = np.array_equal(stored, expected, equal_nan=(dtype == "<f4"))
        c.expect(same, "%s: %d values differ" % (name, int(np.sum(~((stored == expected) | (np.isnan(stored) & np.isnan(expected)) if dtype == "<f4" else (stored == expected))))))
        if dtype == "<f4":  # bitwise too: NaN positions and signs of zero
            c.expect(np.array_equal(stored.view(np.uint32), expected.view(np.uint32)), "%s: float bits differ" % name)
        valid = expected[valid_mask(expected, dtype, missing)]
        c.expect(field["value_range"] == [float(valid.min()), float(valid.max())],
                 "%s value_range %s, expected %s" % (name, field["value_range"], [float(valid.min()), float(valid.max())]))
        ranges = root["brick_range"][name]["0"]
        want = brick_ranges(expected, dtype, missing, brick)
        c.expect(ranges.shape == want.shape, "%s brick_range shape %s" % (name, ranges.shape))
        c.expect(ranges.dtype == np.float32, "%s brick_range dtype %s" % (name, ranges.dtype))
        c.expect(np.array_equal(ranges[:], want, equal_nan=True), "%s brick_range differs" % name)
    for m in meta["meshes"]:
        group = root["meshes"][m["name"]]
        vertices, triangles = mesh_arrays(group["vertices"].shape[0])
        c.expect(group["vertices"].dtype == np.float32, "mesh vertices dtype %s" % group["vertices"].dtype)
        c.expect(group["triangles"].dtype == np.dtype("<u4"), "mesh triangles dtype %s" % group["triangles"].dtype)
        c.expect(np.array_equal(group["vertices"][:], vertices), "mesh vertices differ")
        c.expect(np.array_equal(group["triangles"][:], triangles), "mesh triangles differ")
    c.expect(len(meta["meshes"]) == 1, "expected one mesh, found %d" % len(meta["meshes"]))
    c.finish()


def write(path, nx, ny, nz, steps, brick):
    root = zarr.open_group(path, mode="w-")
    shape = (steps, nz, ny, nx)
    codecs = {  # one field per way of storing chunks, two with numcodecs' CRC32 filter, one nested
        "u8": (numcodecs.Blosc(cname="lz4", clevel=5, shuffle=numcodecs.Blosc.SHUFFLE), ".", None),
        "u16": (numcodecs.Blosc(cname="zstd", clevel=3, shuffle=numcodecs.Blosc.SHUFFLE), ".", [numcodecs.CRC32()]),
        "i16": (None, ".", [numcodecs.CRC32()]),
        "f32": (numcodecs.Blosc(cname="lz4", clevel=1, shuffle=numcodecs.Blosc.BITSHUFFLE), "/", None),
    }
    ranges = root.create_group("brick_range")
    fields = []
    for index, (name, dtype, missing, units) in enumerate(FIELDS):
        values = pattern(index, dtype, missing, shape, brick)
        compressor, separator, filters = codecs[name]
        a = root.create_dataset(name, shape=shape, chunks=(1, brick, brick, brick), dtype=dtype,
                                compressor=compressor, filters=filters,
                                fill_value=np.nan if dtype == "<f4" else 0, order="C",
                                dimension_separator=separator, write_empty_chunks=True)
        a[:] = values
        r = brick_ranges(values, dtype, missing, brick)
        ranges.create_dataset(name, data=r, chunks=(1,) + r.shape[1:], compressor=None, fill_value=np.nan)
        valid = values[valid_mask(values, dtype, missing)]
        field = {"name": name, "type": {"|u1": "uint8", "<u2": "uint16", "<i2": "int16", "<f4": "float32"}[dtype],
                 "value_range": [float(valid.min()), float(valid.max())]}
        if missing is not None:
            field["missing_value"] = missing
        if units:
            field["units"] = units
        fields.append(field)
    vertices, triangles = mesh_arrays(9)
    mesh = root.create_group("meshes").create_group("surface")
    mesh.create_dataset("vertices", data=vertices, chunks=(4, 3), compressor=None)
    mesh.create_dataset("triangles", data=triangles, chunks=(7, 2),
                        compressor=numcodecs.Blosc(cname="zstd", clevel=1, shuffle=numcodecs.Blosc.SHUFFLE))
    root.attrs["apbr"] = {
        "format": "apbr-dataset", "version": 1, "name": "pattern", "description": "written by zarr-python",
        "grid": {"dims": [nx, ny, nz], "spacing": [0.5, 0.25, 2.0], "origin": [1.0, -2.0, 3.0]},
        "fields": fields, "time_values": [0.5 * t for t in range(steps)], "brick_size": brick,
        "meshes": [{"name": "surface", "colour": [0.25, 0.5, 1.0], "opacity": 0.5}],
    }
    print("OK")


def main(argv):
    if len(argv) == 3 and argv[1] == "check":
        check(argv[2])
    elif len(argv) == 8 and argv[1] == "write":
        write(argv[2], *[int(a) for a in argv[3:]])
    else:
        print(__doc__)
        sys.exit(2)


if __name__ == "__main__":
    main(sys.argv)
