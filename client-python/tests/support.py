"""Helpers the tests share: offline renders with ``apbr render`` composited as the server
composites its frames, and image comparisons."""
from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Any, Dict, List, Sequence

import numpy as np

#: Render settings that make frames deterministic on the mesh-free dataset: the expected I-PBR
#: estimator has no variance, one ensemble meets the target, and the moving frame is full size.
EXACT_RENDER: Dict[str, Any] = dict(mode="ipbr", estimator="expected", ensembles=1,
                                    target_quality={"ensembles": 1}, resolution_scale_moving=1.0)
#: A cheap refinement target for tests that only need some still frame.
QUICK_QUALITY = {"ensembles": 4}
#: server/include/apbr/server/frame_encoding.hpp: kFrameBackground, what frames are composited over.
FRAME_BACKGROUND = np.array([0.08, 0.08, 0.1])
CAMERA = {"eye": [60.0, -40.0, 40.0], "target": [24.0, 12.0, 12.0], "up": [0.0, 0.0, 1.0],
          "fov_y_deg": 40.0, "near": 1.0, "far": 500.0}


def composite(rgba: np.ndarray) -> np.ndarray:
    """The server's compositeRgb8: premultiplied colour over the background, in double
    precision, clamped, times 255 rounded half away from zero (std::lround)."""
    alpha = np.clip(rgba[..., 3], 0.0, 1.0).astype(np.float64)[..., None]
    value = rgba[..., :3].astype(np.float64) + (1.0 - alpha) * FRAME_BACKGROUND
    scaled = np.clip(value, 0.0, 1.0) * 255.0
    rounded = np.floor(scaled)
    rounded += (scaled - rounded) >= 0.5
    return rounded.astype(np.uint8)


def read_float_image(path: Path) -> np.ndarray:
    """An EXR as H x W x 4 float32 (OpenImageIO: the library apbr itself writes it with)."""
    import OpenImageIO as oiio
    image = oiio.ImageInput.open(str(path))
    if image is None:
        raise RuntimeError(f"cannot read {path}: {oiio.geterror()}")
    spec = image.spec()
    pixels = image.read_image(0, 0, 0, 4, oiio.FLOAT)
    image.close()
    return np.asarray(pixels, dtype=np.float32).reshape(spec.height, spec.width, 4)


def offline_args(dataset: Path, size: Sequence[int], tfs: Sequence[str] = (), renderer: str = "ipbr",
                 ensembles: int = 1, estimator: str = "expected") -> List[str]:
    args = ["render", "--renderer", renderer, "--dataset", str(dataset), "--size", f"{size[0]}x{size[1]}"]
    if renderer == "ipbr":
        args += ["--estimator", estimator, "--ensembles", str(ensembles)]
    for tf in tfs:
        args += ["--tf", tf]
    return args


def offline_render(apbr: Path, dataset: Path, camera: Dict[str, Any], size: Sequence[int], work: Path,
                   tfs: Sequence[str] = (), step: int = 0) -> np.ndarray:
    """``apbr render`` of one view (the expected I-PBR estimator, one ensemble), composited as a
    frame: H x W x 3 uint8."""
    camera_file = work / "camera.json"
    camera_file.write_text(json.dumps(camera))
    out = work / "offline.exr"
    subprocess.run([str(apbr), *offline_args(dataset, size, tfs), "--camera", str(camera_file),
                    "--step", str(step), "--out", str(out)], check=True, capture_output=True)
    return composite(read_float_image(out))


def offline_png(apbr: Path, dataset: Path, camera: Dict[str, Any], size: Sequence[int], out: Path,
                step: int = 0) -> np.ndarray:
    """``apbr render --camera`` to an 8-bit PNG, read back as written (RGBA, not composited)."""
    from PIL import Image
    camera_file = out.with_suffix(".json")
    camera_file.write_text(json.dumps(camera))
    subprocess.run([str(apbr), *offline_args(dataset, size), "--camera", str(camera_file), "--step", str(step),
                    "--out", str(out)], check=True, capture_output=True)
    return np.array(Image.open(out))


def offline_script(apbr: Path, dataset: Path, path_file: Path, size: Sequence[int], out_dir: Path) -> List[np.ndarray]:
    """``apbr render --script PATH --out DIR``: the 8-bit PNG frames it writes, in order."""
    from PIL import Image
    subprocess.run([str(apbr), *offline_args(dataset, size), "--script", str(path_file), "--out", str(out_dir)],
                   check=True, capture_output=True)
    return [np.array(Image.open(p)) for p in sorted(out_dir.glob("frame_*.png"))]


def mean_squared_difference(a: np.ndarray, b: np.ndarray) -> float:
    """Mean over pixels and channels of the squared difference, in [0, 1] units."""
    d = (a.astype(np.float64) - b.astype(np.float64)) / 255.0
    return float(np.mean(d * d))
