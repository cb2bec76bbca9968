"""StageRun.write_aside: outputs written by a forked child while the body goes on are the body's
outputs (listed, in the staging area); a child's failure fails the stage with its one line; a
body that fails stops its children."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from pipeline.errors import DataError, PipelineError
from stages._runner import StageRun


def _run(tmp_path: Path) -> StageRun:
    cfg = OmegaConf.create({"progress": False})
    return StageRun(stage="demo", cfg=cfg, root=tmp_path / "root", inputs={}, provenance={},
                    staging=tmp_path / "staging")


def test_child_outputs_are_the_stage_outputs(tmp_path: Path):
    run = _run(tmp_path)
    run.write_aside(["a.txt"], lambda: run.write_text("a.txt", f"from {os.getpid()}"))
    run.write_text("b.txt", "from the body")
    run.join_aside()
    assert sorted(run.outputs) == ["demo/a.txt", "demo/b.txt"]
    child_text = (tmp_path / "staging" / "demo" / "a.txt").read_text()
    assert child_text.startswith("from ") and child_text != f"from {os.getpid()}"  # another process
    assert (tmp_path / "staging" / "demo" / "b.txt").read_text() == "from the body"


def test_a_pipeline_error_in_the_child_is_the_stage_error(tmp_path: Path):
    run = _run(tmp_path)

    def fail() -> None:
        raise DataError("flight 3 step 7 is not finite")

    run.write_aside(["a.txt"], fail)
    with pytest.raises(PipelineError, match=r"\Aflight 3 step 7 is not finite\Z"):
        run.join_aside()


def test_a_bug_in_the_child_keeps_its_traceback(tmp_path: Path):
    run = _run(tmp_path)
    run.write_aside(["a.txt"], lambda: {}["missing"])
    with pytest.raises(RuntimeError, match="status 1") as info:
        run.join_aside()
    assert "KeyError: 'missing'" in str(info.value) and "Traceback" in str(info.value)


def test_close_stops_a_child_the_failed_body_left_running(tmp_path: Path):
    run = _run(tmp_path)
    run.write_aside(["a.txt"], lambda: time.sleep(60))
    (pid,) = run._aside
    start = time.perf_counter()
    run.close()
    assert time.perf_counter() - start < 5
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)  # reaped: no such child any more
    assert run._aside == {}
