"""The ladder: its file checked, the table built from rungs' tables, a failed rung named."""

from __future__ import annotations

from pathlib import Path

import pytest

from pipeline.errors import ConfigError, PipelineError
from stages import ladder

REPO = Path(__file__).resolve().parent.parent


def test_the_shipped_ladder_ends_at_the_flying_experiment():
    cfg = ladder.load_ladder(REPO / "conf" / "ladder" / "paper.yaml")
    assert cfg["experiment"] == "paper" and cfg["rungs"][0]["overrides"] == []
    flying = next(r for r in cfg["rungs"] if r["name"] == "paper_flying")
    # The rung is the experiment: the same departures as conf/experiment/paper_flying.yaml.
    from omegaconf import OmegaConf
    exp = OmegaConf.load(REPO / "conf" / "experiment" / "paper_flying.yaml")
    assert "identify=ls" in flying["overrides"] and {"override /identify": "ls"} in list(exp.defaults)
    assert f"simulate.excitation.amplitude={exp.simulate.excitation.amplitude}" in flying["overrides"]
    assert f"design.uncontrollable={exp.design.uncontrollable}" in flying["overrides"]
    assert "evaluate.hover_recovery.random_heading=false" in flying["overrides"]
    assert exp.evaluate.hover_recovery.random_heading is False


@pytest.mark.parametrize("text, key", [
    ("rungs: [{name: a}]\n", "experiment"),
    ("experiment: paper\nrungs: []\n", "rungs"),
    ("experiment: paper\nrungs: [{name: a}, {name: a}]\n", "rungs[1].name"),
    ("experiment: paper\nrungs: [{name: a, overrides: x=1}]\n", "rungs[0].overrides"),
])
def test_a_bad_ladder_names_its_key(tmp_path: Path, text: str, key: str):
    path = tmp_path / "l.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=key.replace("[", r"\[").replace("]", r"\]")):
        ladder.load_ladder(path)


def _rung(folder: Path, nrmse: dict[str, float], diverged: int, rms: str, success: int) -> None:
    (folder / "evaluate").mkdir(parents=True)
    (folder / "evaluate" / "nrmse.csv").write_text(
        "horizon,group,mean\n" + "".join(f"150,{g},{v}\n500,{g},{10 * v}\n" for g, v in nrmse.items()))
    (folder / "evaluate" / "closed_loop.csv").write_text(
        "controller,group,rms_mean,n_flights,n_diverged\n"
        f"koopman_lqr,position,{rms},20,{diverged}\nkoopman_lqr,velocity,0.1,20,{diverged}\n")
    (folder / "evaluate" / "hover_recovery.csv").write_text(
        f"controller,n_trials,n_success,n_diverged\nkoopman_lqr,100,{success},{100 - success}\n")


def test_table_reads_each_rung_and_compares_with_table_ii(tmp_path: Path):
    cfg = {"experiment": "paper", "rungs": [{"name": "a", "overrides": []},
                                            {"name": "b", "overrides": ["identify=ls", "x=1"]}]}
    _rung(tmp_path / "a", {"position": 2.0, "velocity": 4.0, "euler": 6.1, "angular_velocity": 8.9, "mean": 5.3},
          20, "nan", 0)
    _rung(tmp_path / "b", {"position": 0.1, "velocity": 0.3, "euler": 1.0, "angular_velocity": 0.6, "mean": 0.5},
          0, "0.0002", 100)
    rows = ladder.table(cfg, tmp_path)
    assert rows[0]["rung"].startswith("Table II") and rows[0]["nrmse_euler"] == pytest.approx(2.4398)
    a, b = rows[1], rows[2]
    assert a["below_table_ii"] is False and a["helices_diverged"] == "20/20" and a["tracking_position_rms_m"] == "-"
    assert b["below_table_ii"] is True and b["hover_success"] == "100/100" and b["adds"] == "identify=ls x=1"
    assert b["nrmse_mean"] == pytest.approx(0.5)  # the first horizon, not H = 500


def test_a_rung_that_did_not_finish_is_named(tmp_path: Path):
    with pytest.raises(PipelineError, match="nrmse.csv"):
        ladder.table({"experiment": "paper", "rungs": [{"name": "gone"}]}, tmp_path)
