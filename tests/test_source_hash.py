"""Each stage's source hash covers the modules that stage runs, and only those."""

from __future__ import annotations

import shutil
from pathlib import Path

from pipeline.provenance import import_closure, source_hash

REPO = Path(__file__).resolve().parent.parent
STAGES = ("simulate", "lift", "identify", "design", "evaluate")


def copy_sources(dest: Path) -> Path:
    for package in ("pipeline", "stages"):
        shutil.copytree(REPO / package, dest / package, ignore=shutil.ignore_patterns("__pycache__"))
    return dest


def hashes(root: Path) -> dict[str, str]:
    return {s: source_hash(root, f"stages.{s}") for s in STAGES}


def test_editing_the_plots_reruns_only_the_stages_that_draw(tmp_path: Path):
    root = copy_sources(tmp_path)
    before = hashes(root)
    with open(root / "pipeline" / "plots.py", "a") as fh:
        fh.write("# a comment\n")
    after = hashes(root)
    assert {s for s in STAGES if before[s] != after[s]} == {"design", "evaluate"}
    with open(root / "pipeline" / "regression.py", "a") as fh:
        fh.write("# a comment\n")
    again = hashes(root)
    # The fit's module reaches every stage that flies a controller: the controller registry
    # imports pipeline.bilinear_mpc, whose builder loads the model (pipeline.model, which fits
    # with pipeline.regression). lift flies none and fits nothing.
    assert {s for s in STAGES if after[s] != again[s]} == {"simulate", "identify", "design", "evaluate"}
    with open(root / "stages" / "_runner.py", "a") as fh:
        fh.write("# a comment\n")
    assert all(again[s] != h for s, h in hashes(root).items())  # every stage runs through it


def test_imports_inside_functions_and_parent_packages_count(tmp_path: Path):
    (tmp_path / "stages").mkdir()
    (tmp_path / "pipeline").mkdir()
    (tmp_path / "stages" / "__init__.py").write_text("")
    (tmp_path / "pipeline" / "__init__.py").write_text("")
    (tmp_path / "stages" / "one.py").write_text("def body():\n    from pipeline import heavy\n")
    (tmp_path / "pipeline" / "heavy.py").write_text("import numpy\nfrom pipeline.light import f\n")
    (tmp_path / "pipeline" / "light.py").write_text("f = 1\n")
    (tmp_path / "pipeline" / "unused.py").write_text("g = 1\n")
    assert import_closure(tmp_path, "stages.one") == {
        "stages/__init__.py", "stages/one.py", "pipeline/__init__.py", "pipeline/heavy.py", "pipeline/light.py"}
    h = source_hash(tmp_path, "stages.one")
    (tmp_path / "pipeline" / "unused.py").write_text("g = 2\n")
    assert source_hash(tmp_path, "stages.one") == h
    (tmp_path / "pipeline" / "light.py").write_text("f = 2\n")
    assert source_hash(tmp_path, "stages.one") != h
    # A module that is not there falls back to the whole tree.
    assert source_hash(tmp_path, "stages.missing") == source_hash(tmp_path)


def test_modules_imported_by_name_count(tmp_path: Path):
    """A registry importing modules by name (``importlib.import_module("pipeline.x")``), and a
    config naming a module (a controller's ``module:``), bring those modules into the hash."""
    from pipeline.provenance import named_modules

    for package in ("stages", "pipeline"):
        (tmp_path / package).mkdir()
        (tmp_path / package / "__init__.py").write_text("")
    (tmp_path / "stages" / "one.py").write_text("from pipeline import registry\n")
    (tmp_path / "pipeline" / "registry.py").write_text(
        "import importlib\nBUILTIN = ('pipeline.builtin',)\n"
        "def load(name):\n    for m in BUILTIN:\n        importlib.import_module(m)\n")
    (tmp_path / "pipeline" / "builtin.py").write_text("x = 1\n")
    (tmp_path / "pipeline" / "plugin.py").write_text("y = 1\n")
    assert "pipeline/builtin.py" in import_closure(tmp_path, "stages.one")
    config = {"controller": {"mine": {"type": "mine", "module": "pipeline.plugin"}}, "note": "pipeline"}
    assert named_modules(config) == ("pipeline.plugin",)
    h = source_hash(tmp_path, "stages.one", named_modules(config))
    (tmp_path / "pipeline" / "plugin.py").write_text("y = 2\n")
    assert source_hash(tmp_path, "stages.one", named_modules(config)) != h
    h = source_hash(tmp_path, "stages.one")
    (tmp_path / "pipeline" / "builtin.py").write_text("x = 2\n")
    assert source_hash(tmp_path, "stages.one") != h


def test_every_stage_that_flies_a_controller_hashes_the_mpc():
    """The controller registry imports pipeline.mpc by name: editing it reruns those stages."""
    for stage in ("simulate", "design", "evaluate", "stress"):
        assert "pipeline/mpc.py" in import_closure(REPO, f"stages.{stage}"), stage
    assert "pipeline/mpc.py" not in import_closure(REPO, "stages.lift")


def test_thread_settings_and_figure_packages_are_in_the_fingerprint(monkeypatch):
    from pipeline import provenance

    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    prov = provenance.build_provenance("lift", {"lift": {}}, {}, REPO, 0, REPO)
    assert prov["versions"]["matplotlib"] and prov["versions"]["pillow"] and prov["versions"]["osqp"]
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    one = provenance.build_provenance("lift", {"lift": {}}, {}, REPO, 0, REPO)
    assert one["environment"]["OMP_NUM_THREADS"] == "1"
    assert provenance.fingerprint(one) != provenance.fingerprint(prov)
    for name in ("MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        monkeypatch.setenv(name, "7")
        assert provenance.fingerprint(provenance.build_provenance("lift", {"lift": {}}, {}, REPO, 0, REPO)) \
            != provenance.fingerprint(one)
