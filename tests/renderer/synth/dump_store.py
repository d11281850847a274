"""Reads a synthetic-scene store with python3-zarr, the independent peer of DESIGN.md 4.

usage: dump_store.py STORE OUTDIR
Writes OUTDIR/<field>.raw (the whole (t, z, y, x) uint8 array as zarr decodes it) for the fields
rbc and platelet, and prints one JSON line describing what it found.
"""
import json
import sys

import numpy as np
import zarr


def main(store, outdir):
    group = zarr.open_group(store, mode="r")
    report = {"fields": {}}
    for name in ("rbc", "platelet"):
        array = group[name]["0"]  # level 0 of the field's multiscales image
        data = np.asarray(array[...])
        if data.dtype != np.uint8:
            raise SystemExit(f"{name}: dtype {data.dtype}, expected uint8")
        data.tofile(f"{outdir}/{name}.raw")
        report["fields"][name] = {"shape": list(data.shape), "chunks": list(array.chunks), "max": int(data.max())}
    vertices = np.asarray(group["meshes/vessel_wall/vertices"][...])
    triangles = np.asarray(group["meshes/vessel_wall/triangles"][...])
    report["vertices"] = int(vertices.shape[0])
    report["triangles"] = int(triangles.shape[0])
    report["name"] = group.attrs["apbr"]["name"]
    print(json.dumps(report))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
