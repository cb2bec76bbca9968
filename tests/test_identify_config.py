"""The identification method as a config group: each option carries its own hyperparameters."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from pipeline.errors import ConfigError
from stages import identify
from stages.config import register

CONF = Path(__file__).resolve().parent.parent / "conf"


def config(*overrides: str):
    register()
    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        return compose("config", overrides=list(overrides))


def test_each_method_option_selects_its_method_and_parameters():
    assert identify.configure(config()).method == "ls"
    assert identify.configure(config("experiment=paper")).method == "tls"
    params = identify.configure(config("identify=l1", "identify.l1.alpha=2e-3"))
    assert (params.method, params.alpha, params.accumulate) == ("l1", 2e-3, "refined")
    assert identify.configure(config("identify=dmdc")).method == "ls"  # dmdc fits by ls
    # A group on the command line wins over the experiment's choice.
    assert identify.configure(config("experiment=paper", "identify=ls")).method == "ls"


def test_l1_without_its_section_says_how_to_select_it():
    with pytest.raises(ConfigError) as err:
        identify.configure(config("identify.method=l1"))
    assert err.value.key == "identify.l1" and "identify=l1" in err.value.message


def test_no_value_lives_in_the_schema():
    # Every default is in conf/: the schema alone has nothing but MISSING (or an absent section).
    from stages.config import Config

    schema = OmegaConf.structured(Config)

    def leaves(node):
        if isinstance(node, dict):
            for value in node.values():
                yield from leaves(value)
        else:
            yield node

    values = list(leaves(OmegaConf.to_container(schema)))
    assert len(values) > 50 and set(values) == {"???", None}
    assert schema.identify.l1 is None
    assert not OmegaConf.missing_keys(config()) and not OmegaConf.missing_keys(config("experiment=paper"))


@pytest.mark.parametrize("overrides", [("experiment=paper",), ("study=noise",), ("study=data",)])
def test_the_paper_and_the_studies_fit_one_linear_model(overrides):
    """improved's prediction-model extras (bilinear terms, thrust products) stay out of the paper
    experiment and of the studies composed on top of the default experiment."""
    cfg = config(*overrides)
    assert list(cfg.identify.bilinear) == [] and cfg.identify.input_quadratic is False
    assert cfg.identify.control_observables is None


def test_improved_predicts_with_the_thrust_products():
    cfg = config()
    assert cfg.identify.input_quadratic is True and len(cfg.identify.bilinear) == 18
