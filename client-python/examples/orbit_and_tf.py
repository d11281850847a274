# %% [markdown]
# # Orbit a dataset and change its transfer function
#
# A notebook in the percent format (Jupyter opens it with jupytext; VS Code and Spyder run its
# cells as they are), and a script: `python3 orbit_and_tf.py --url ws://127.0.0.1:8080/ws`.
# Start a server first, for example `./deploy/run.sh`, which serves the sample scene.

# %%
from __future__ import annotations

import argparse
from pathlib import Path
from typing import List, Optional, Tuple

import matplotlib.pyplot as plt
import numpy as np

from apbr_client import Session


def run(url: str = "ws://127.0.0.1:8080/ws", out_dir: str = "example-output", dataset: Optional[str] = None,
        viewport: Tuple[int, int] = (256, 256), ensembles: int = 16, token: Optional[str] = None) -> List[Path]:
    """Opens ``dataset`` (default: the first the server lists), renders four views around it,
    then the same view with the first field's opacity tripled, and draws them with matplotlib
    next to that field's histogram. Returns the files written into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    with Session(url, token=token, viewport=viewport) as s:
        # %% Open the dataset; refine each view to a few ensembles only, to keep this quick.
        s.quality(ensembles=ensembles)
        name = dataset or s.dataset_names[0]
        opened = s.open(name)
        print(f"opened {name}: {[tf['field'] for tf in opened['transfer_functions']]}")

        # %% Orbit: four refined views, 90 degrees apart.
        views = []
        for i in range(4):
            if i:
                s.orbit(90)
            frame = s.still_frame()
            views.append(frame.image)
            written.append(s.save(out / f"orbit_{i}.png"))

        # %% Change the first field's transfer function: the same colours, opacity tripled.
        tf = opened["transfer_functions"][0]
        s.tf(tf["field"], colour=tf["colour"], domain=tf["domain"], dt_ref=tf["dt_ref"],
             opacity=[[value, min(1.0, 3 * alpha)] for value, alpha in tf["opacity"]])
        denser = s.still_frame()
        written.append(s.save(out / "denser.png"))
        histogram = s.histogram(tf["field"])
        print(s.stats()["renderer"], denser.header)

    # %% Show the frames as arrays, the way any other image is shown.
    figure, axes = plt.subplots(1, 6, figsize=(18, 3.2))
    for i, image in enumerate(views):
        axes[i].imshow(image)
        axes[i].set_title(f"orbit {90 * i} deg")
    axes[4].imshow(denser.image)
    axes[4].set_title(f"{tf['field']} opacity x3")
    for a in axes[:5]:
        a.axis("off")
    centres = 0.5 * (histogram.edges[:-1] + histogram.edges[1:])
    axes[5].bar(centres, np.maximum(histogram.bins, 1), width=np.diff(histogram.edges), log=True)
    axes[5].set_title(f"{tf['field']} histogram")
    figure.tight_layout()
    figure_path = out / "orbit_and_tf.png"
    figure.savefig(figure_path, dpi=80)
    written.append(figure_path)
    plt.show()
    return written


# %%
if __name__ == "__main__":
    import matplotlib
    matplotlib.use("Agg")  # as a script: write the figure, open no window
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--url", default="ws://127.0.0.1:8080/ws")
    parser.add_argument("--out", default="example-output")
    parser.add_argument("--dataset")
    parser.add_argument("--size", default="256x256", help="viewport WxH")
    parser.add_argument("--ensembles", type=int, default=16, help="refinement target")
    parser.add_argument("--token", help="the server's token, if it requires one")
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    for path in run(args.url, args.out, args.dataset, (width, height), args.ensembles, args.token):
        print(path)
