"""Extension points: every registry refuses a second entry of one name, and an identification
method and an observable family added from outside the repository (one module + one YAML each,
in a temporary folder) run through ``lift`` and ``identify``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from pipeline.controller_registry import CONTROLLER_TYPES, no_parameters, register
from pipeline.errors import ConfigError
from pipeline.observables import OBSERVABLE_FAMILIES
from pipeline.regression import IDENTIFICATION_METHODS, fit
from pipeline.registry import Registry
from pipeline.trajectories import TRAJECTORY_FAMILIES, HelixFamily
from test_stages import REPO, TINY


@pytest.mark.parametrize("registry, name", [
    (IDENTIFICATION_METHODS, "ls"), (OBSERVABLE_FAMILIES, "R"), (TRAJECTORY_FAMILIES, "helix"),
    (CONTROLLER_TYPES, "pid"),
])
def test_every_registry_refuses_a_duplicate_name(registry: Registry, name: str):
    before = registry[name]
    with pytest.raises(ValueError, match=f"{name!r} is registered twice"):
        registry.register(name, object())
    assert registry[name] is before


def test_controller_register_decorator_refuses_a_duplicate():
    with pytest.raises(ValueError, match="controller type 'koopman_lqr' is registered twice"):
        register("koopman_lqr", check=no_parameters)(lambda cfg, ctx: None)


def test_lookup_names_the_key_and_lists_the_valid_names():
    with pytest.raises(ConfigError, match="unknown trajectory family 'spiral'; valid: helix, lemniscate, multisine") as info:
        TRAJECTORY_FAMILIES.get_entry("spiral", "family")
    assert info.value.key == "family"
    with pytest.raises(ConfigError, match="cannot import 'no_such_module'") as info:
        TRAJECTORY_FAMILIES.get_entry("helix", "families.helix.family", "no_such_module")
    assert info.value.key == "families.helix.module"
    assert TRAJECTORY_FAMILIES["helix"] is HelixFamily and "helix" in TRAJECTORY_FAMILIES


SPEED2 = '''
"""The squared speed |v|^2 (m^2/s^2): one observable family."""
import numpy as np
from pipeline.observables import OBSERVABLE_FAMILIES, ObservableFamily


class Speed2(ObservableFamily):
    def __init__(self, scale=1.0):
        self.scale = float(scale)

    def names(self):
        return ["|v|^2"]

    def evaluate(self, x):
        return self.scale * np.sum(x[..., 3:6] ** 2, axis=-1, keepdims=True)


OBSERVABLE_FAMILIES.register("speed2", Speed2)
'''

RIDGE = '''
"""Ridge regression on the rank-r SVD of the scaled regressors: one identification method."""
from pipeline.regression import IDENTIFICATION_METHODS


@IDENTIFICATION_METHODS.register("ridge")
def solve(x_f, y_f, left, sv, right_h, r, params, warnings):
    alpha = float(params.options.get("alpha", 0.0))
    s = sv[:r]
    theta = right_h[:r].T @ ((left[:, :r].T @ y_f) * (s / (s * s + alpha))[:, None])
    return theta, r, {"ridge": {"alpha": alpha}}
'''


def test_a_method_and_an_observable_family_from_a_temporary_folder_run_through_identify(tmp_path: Path):
    ext = tmp_path / "ext"
    (ext / "my_ext").mkdir(parents=True)
    (ext / "my_ext" / "__init__.py").write_text("")
    (ext / "my_ext" / "speed2.py").write_text(SPEED2)
    (ext / "my_ext" / "ridge.py").write_text(RIDGE)
    conf = tmp_path / "conf"
    (conf / "lift").mkdir(parents=True)
    (conf / "identify").mkdir()
    (conf / "lift" / "speed2.yaml").write_text(textwrap.dedent("""\
        defaults: [paper, _self_]  # the shipped lift settings (lift.smooth, ...) under our own
        observables: [{name: const}, {name: x}, {name: speed2, module: my_ext.speed2, scale: 2.0}]
        dedup: false
        frame: world
        frame_window: 1
        """))
    (conf / "identify" / "ridge.yaml").write_text(textwrap.dedent("""\
        defaults: [common, _self_]
        method: ridge
        module: my_ext.ridge
        options: {alpha: 0.0}
        """))
    root = tmp_path / "artifacts"
    env = dict(os.environ, PYTHONHASHSEED="0", PYTHONPATH=os.pathsep.join([str(ext), str(REPO)]))
    env.pop("HYDRA_FULL_ERROR", None)
    overrides = [f"artifacts_dir={root}", *TINY, f"hydra.searchpath=[file://{conf}]", "lift=speed2",
                 "identify=ridge", "experiment=paper", "cache=false"]
    for stage in ("simulate", "lift", "identify"):
        proc = subprocess.run([sys.executable, "-m", f"stages.{stage}", *overrides], cwd=REPO, env=env,
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, f"{stage}:\n{proc.stdout}\n{proc.stderr}"
    lifted = np.load(root / "lift/lifted.npz")
    assert list(lifted["names"])[-1] == "|v|^2"
    # The lifting stores the family's module, so the model file lifts new states by itself.
    assert {"name": "speed2", "module": "my_ext.speed2", "scale": 2.0} in json.loads(str(lifted["lifting"]))["observables"]
    np.testing.assert_allclose(lifted["z"][:, -1], 2.0 * np.sum(lifted["z"][:, 4:7] ** 2, axis=1), rtol=1e-15)
    model = np.load(root / "identify/model.npz")
    assert str(model["method"]) == "ridge" and json.loads(str(model["info"]))["ridge"] == {"alpha": 0.0}
    # With alpha = 0 ridge is least squares on the same rank: the same model as the built-in ls.
    train = lifted["split"] == "train"
    ls = fit(lifted["z"][train], lifted["z_next"][train], lifted["u"][train], "ls")
    np.testing.assert_allclose(model["A"], ls.A, rtol=0, atol=1e-9 * np.abs(ls.A).max())
    np.testing.assert_allclose(model["B"], ls.B, rtol=0, atol=1e-9 * np.abs(ls.B).max())
