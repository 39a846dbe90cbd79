"""Scenario files: defaults, validation errors that name the field, write-back."""

import pytest

from protocol.scenario import ScenarioError, dump_scenario, parse_scenario

FULL = """
name = "pentagon-cuf"
seed = 1
duration = 60.0
stop_when_formed = true
stepping = "lockstep"
[robots]
count = 5
speed = 2.5
[formation]
shape = "polygon"
side = 5.0
[sensing]
graph = "knearest"
k = 3
[world]
dt = 0.1
[[events]]
t = 30.0
formation = { shape = "line", spacing = 5.0, use_reference = false, slots = "by_id" }
[faults]
drop_prob = 0.1
[network]
namespace = "x"
[controller]
mode = "cuf"
lam = 100
eps_r = 0.2
"""


def test_a_full_scenario_loads_and_writes_back_equal():
    s = parse_scenario(FULL)
    assert (s.name, s.seed, s.controller, s.robots.speed, s.sensing.k) == ("pentagon-cuf", 1, "cuf", 2.5, 3)
    assert s.events[0].formation.shape == "line" and not s.events[0].formation.use_reference
    assert s.controller_params == {"lam": 100, "eps_r": 0.2}
    assert s.eps()[0] == 0.2 and s.steps == 600
    assert parse_scenario(dump_scenario(s)) == s
    assert s.with_overrides(seed=9, duration=1.0).steps == 10


def test_defaults_and_top_level_controller_string():
    s = parse_scenario('controller = "infinite"')
    assert s.controller == "infinite" and s.robots.count == 5 and s.world.substeps == 10
    assert s.formation.slots == "assigned" and s.sensing.graph == "complete"


@pytest.mark.parametrize("text,field", [
    ("[robots]\nspeed = -1.0", "robots.speed: must be > 0"),
    ("[robots]\ncount = 1", "robots.count"),
    ("[robots]\nwheels = 3", "robots.wheels: unknown key"),
    ("colour = 'red'", "colour: unknown key"),
    ("stepping = 'sometimes'", "stepping: expected one of"),
    ("[formation]\nshape = 'explicit'", "formation.deltas: required"),
    ("[formation]\nslots = 'random'", "formation.slots"),
    ("[world]\ndt = 'fast'", "world.dt: expected a number"),
    ("[faults]\ndrop_prob = 2.0", "faults.drop_prob"),
    ("[network]\nnamespace = 'a/*'", "namespace"),
    ("[network]\nendpoint = 'localhost'", "network.endpoint"),
    ("[[events]]\nt = 1.0", "events[0].formation: required"),
    ("[robots]\ncount = 2\ninitial = [[0.0, 0.0, 0.0]]", "robots.initial"),
    ("[controller]\nmode = 'mpc-typo'", "controller.mode"),
    ("[controller]\neps_r = -1", "controller.eps_r"),
    ("seed = -3", "seed: must be >= 0"),
    ("duration = 0.01", "duration"),
    ("this is not toml", "not valid TOML"),
])
def test_invalid_scenarios_name_the_field(text, field):
    with pytest.raises(ScenarioError) as info:
        parse_scenario(text)
    assert field in str(info.value)
