"""The config tree as plain tables: what `hexa config`, the flight log's
parameters and the scenario merge read.  The fast conversion must give what
``dataclasses.asdict`` gives, and building from it must give back the same
config (a sweep builds a config per run from these tables)."""
import dataclasses

import pytest

from offboard.config import Config, ConfigError, build, config_from_dict, load_config, to_dict
from offboard.mission import effective_config, load_scenario


@pytest.mark.parametrize("name", ["paper-sim", "paper-experiment", "contact-10s", "tank-contact-loss"])
def test_tables_equal_asdict_and_build_back_the_same_config(name):
    cfg = load_config()
    sc = load_scenario(name)
    assert to_dict(cfg) == dataclasses.asdict(cfg)
    assert to_dict(sc) == dataclasses.asdict(sc)          # tuples stay tuples, lists lists
    eff = effective_config(cfg, sc)
    assert config_from_dict(to_dict(eff)) == eff


def test_tables_are_copies_not_views_of_the_config():
    cfg = load_config()
    d = to_dict(cfg)
    d["vehicle"]["inertia_kg_m2"][0] = 99.0
    assert cfg.vehicle.inertia_kg_m2[0] != 99.0


def test_cached_build_plan_still_refuses_unknown_and_bad_keys():
    with pytest.raises(ConfigError, match=r"tank\.initial_joules: unknown key \(did you mean 'initial_J'\?\)"):
        build(Config, {"tank": {"initial_joules": 0.5}})
    with pytest.raises(ConfigError, match=r"tank\.eta1: expected a number"):
        build(Config, {"tank": {"eta1": "high"}})
