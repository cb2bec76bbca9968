"""Every script in ``examples/`` runs, in a scratch folder, on small data."""

from __future__ import annotations

import csv
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
REPO = EXAMPLES.parent


def run(script: str, *args: str, cwd: Path) -> str:
    env = dict(os.environ, PYTHONPATH=str(REPO), MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, str(EXAMPLES / script), *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"{script}:\n{proc.stdout}\n{proc.stderr}"
    return proc.stdout


def test_every_example_is_tested():
    assert {p.name for p in EXAMPLES.glob("*.py")} == {
        "fit_on_your_own_arrays.py", "predict_with_a_trained_model.py", "fly_a_controller.py",
        "plot_a_sweep_summary.py"}


def test_fit_predict_and_fly(tmp_path: Path):
    out = run("fit_on_your_own_arrays.py", "--out", "model.npz", "--flights", "6", cwd=tmp_path)
    assert (tmp_path / "model.npz").is_file()
    # A model of the vehicle: 1 s ahead within 2 cm on flights it was not fitted on.
    assert float(re.search(r"max ([0-9.e+-]+) m", out).group(1)) < 0.02
    out = run("predict_with_a_trained_model.py", "model.npz", "--horizon", "100", cwd=tmp_path)
    assert len(re.findall(r"^flight/\d: position error", out, flags=re.M)) == 4
    out = run("fly_a_controller.py", "model.npz", "--duration", "3", cwd=tmp_path)
    # Koopman-LQR tracks the helix to centimetres once the initial offset has decayed.
    assert float(re.search(r"position RMS after the first second ([0-9.e+-]+) m", out).group(1)) < 0.05


def test_plot_a_sweep_summary(tmp_path: Path):
    with (tmp_path / "summary.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["simulate.measurement_noise.level", "seed", "nrmse_mean_h150"])
        for level in (0.0, 0.5, 1.0):
            for seed in (0, 1):
                writer.writerow([level, seed, 1.0 + level + 0.1 * seed])
    out = run("plot_a_sweep_summary.py", "summary.csv", "--against", "simulate.measurement_noise.level",
              "--metric", "nrmse_mean_h150", "--out", "noise.png", cwd=tmp_path)
    assert "simulate.measurement_noise.level = 0.5: nrmse_mean_h150 mean 1.55 (n = 2)" in out
    assert (tmp_path / "noise.png").stat().st_size > 0


@pytest.mark.slow
def test_the_api_reference_builds_offline(tmp_path: Path):
    """``make docs``: pdoc renders the public API and the model module's NumPy docstrings."""
    proc = subprocess.run(["make", "-s", "docs", f"DOCS_DIR={tmp_path}", f"PY={sys.executable}"], cwd=REPO,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    page = (tmp_path / "pipeline" / "model.html").read_text()
    assert "KoopmanModel" in page and "Parameters" in page and "linearise" in page
    assert "KoopmanModel" in (tmp_path / "pipeline.html").read_text()
