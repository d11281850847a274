"""The example keeps running: in this process (its messages checked against the schema), and as
a script from a fresh virtual environment the package is pip-installed into."""
from __future__ import annotations

import functools
import os
import runpy
import subprocess
import sys
import venv

import numpy as np
import pytest
from PIL import Image

import apbr_client
from conftest import CLIENT_ROOT

EXAMPLE = CLIENT_ROOT / "examples/orbit_and_tf.py"


def test_the_example_orbits_changes_the_tf_and_draws_the_frames(server, schema, tmp_path, monkeypatch):
    import matplotlib
    matplotlib.use("Agg")
    checked = functools.partial(apbr_client.Session, on_send=schema.on_send, on_receive=schema.on_receive)
    monkeypatch.setattr(apbr_client, "Session", checked)
    example = runpy.run_path(str(EXAMPLE))
    written = example["run"](server.url, str(tmp_path), "sample", (64, 64), 4)
    names = [p.name for p in written]
    assert names == ["orbit_0.png", "orbit_1.png", "orbit_2.png", "orbit_3.png", "denser.png", "orbit_and_tf.png"]
    views = [np.array(Image.open(p)) for p in written[:5]]
    assert all(v.shape == (64, 64, 3) for v in views)
    assert not np.array_equal(views[0], views[1])  # the orbit turned the view
    assert not np.array_equal(views[0], views[4])  # and the TF changed it
    assert schema.problems == []


def test_pip_installs_the_package_into_a_fresh_environment_that_runs_the_example(server, tmp_path):
    # With the system's site packages for numpy, Pillow and websockets (Debian's), and no
    # package index: the in-tree build backend needs nothing from one. The environment is made
    # without a pip of its own (ensurepip takes longer than the rest of this test); this
    # interpreter's pip installs into it.
    environment = tmp_path / "venv"
    venv.create(environment, system_site_packages=True, with_pip=False)
    python = environment / "bin/python"
    env = {k: v for k, v in os.environ.items() if not k.startswith("PIP_") and k != "PYTHONPATH"}
    env["PIP_NO_INDEX"] = "1"
    install = subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--quiet",
                              str(CLIENT_ROOT)], capture_output=True, text=True, env=env, cwd=tmp_path)
    if "No module named pip" in install.stderr:
        message = f"{sys.executable} has no pip (Debian: python3-pip)"
        if os.environ.get("APBR_REQUIRE_ALL") == "1":
            pytest.fail(message)
        pytest.skip(message)
    assert install.returncode == 0, install.stdout + install.stderr
    where = subprocess.run([str(python), "-c", "import apbr_client; print(apbr_client.__file__)"],
                           capture_output=True, text=True, env=env, cwd=tmp_path, check=True).stdout
    assert where.startswith(str(environment)), where
    run = subprocess.run([str(python), str(EXAMPLE), "--url", server.url, "--out", str(tmp_path / "out"),
                          "--dataset", "sample", "--size", "48x48", "--ensembles", "2"],
                         capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
    assert (tmp_path / "out/orbit_and_tf.png").is_file()
    assert np.array(Image.open(tmp_path / "out/denser.png")).shape == (48, 48, 3)
