"""Every scenario field's bad value, generated from the schema (protocol.scenario's dataclasses):
a wrong type, an out-of-range value, an unknown key in every table, a missing required key.
Each error names the field, and ``python -m launch`` starts nothing (exit 2).
"""

from __future__ import annotations

import dataclasses

import pytest

from protocol import scenario as S

TABLES = {"robots": S.RobotsSpec, "formation": S.FormationSpec, "sensing": S.SensingSpec,
          "world": S.WorldSpec, "faults": S.FaultsSpec, "network": S.NetworkSpec, "backend": S.BackendSpec}
TOP = ("name", "seed", "duration", "stop_when_formed", "stepping")
MATRICES = {"initial", "deltas", "size", "points", "namespaces", "offsets"}  # need another field to be read; covered below


def _wrong_type(kind: str):
    return {"int": "1.5", "float": '"fast"', "str": "5", "bool": '"yes"'}[kind]


def _kind(cls, name: str) -> str:
    annotation = {f.name: f.type for f in dataclasses.fields(cls)}[name]
    return str(annotation).split()[0]


def _cases():
    cases = []
    for name in TOP:
        kind = _kind(S.Scenario, name)
        cases.append((f"{name} = {_wrong_type(kind)}", name, "type"))
        if kind in ("int", "float"):
            cases.append((f"{name} = -1", name, "range"))
        if name == "stepping":
            cases.append((f'{name} = "nonsense"', name, "choice"))
    for table, cls in TABLES.items():
        for f in dataclasses.fields(cls):
            if f.name in MATRICES:
                continue
            kind = _kind(cls, f.name)
            where = f"{table}.{f.name}"
            cases.append((f"[{table}]\n{f.name} = {_wrong_type(kind)}", where, "type"))
            if kind in ("int", "float"):  # every number of the format is > 0 or >= 0
                cases.append((f"[{table}]\n{f.name} = -1", where, "range"))
            if kind == "str" and table != "network":
                cases.append((f'[{table}]\n{f.name} = "nonsense"', where, "choice"))
        cases.append((f"[{table}]\nbogus_key = 1", f"{table}.bogus_key", "unknown"))
    cases += [
        ("bogus_key = 1", "bogus_key", "unknown"),
        ("[[events]]\nformation = { shape = 'line' }", "events[0].t", "missing"),
        ("[[events]]\nt = 1.0", "events[0].formation", "missing"),
        ("[[events]]\nt = 1.0\nformation = { shape = 'line', bogus_key = 1 }", "events[0].formation.bogus_key",
         "unknown"),
        ("[formation]\nshape = 'explicit'", "formation.deltas", "missing"),
        ("[formation]\nshape = 'explicit'\ndeltas = 'x'", "formation.deltas", "type"),
        ("[formation]\nshape = 'lattice'\nregion = 'rect'\nsize = 'x'", "formation.size", "type"),
        ("[formation]\nshape = 'lattice'\nregion = 'rect'\nsize = [5.0, -1.0]", "formation.size[1]", "range"),
        ("[formation]\nshape = 'points'", "formation.points", "missing"),
        ("[formation]\nshape = 'points'\npoints = [[0.0, 0.0], [1.0, 'a']]", "formation.points", "type"),
        ("[robots]\ncount = 2\ninitial = [[0.0, 0.0, 0.0, 'a'], [1.0, 1.0, 0.0, 1.0]]", "robots.initial[0][3]",
         "type"),
        ("[robots]\ncount = 2\ninitial = [[0.0, 0.0, 0.0, 1.0]]", "robots.initial", "range"),
        ("[sensing]\nk = 5", "sensing.k", "range"),
        ("[robots]\ncount = 1025", "robots.count", "range"),
        ("[faults]\ndrop_prob = 1.5", "faults.drop_prob", "range"),
        ("[network]\nlease_ms = 99", "network.lease_ms", "range"),
        ("[network]\nnamespace = 'a//b'", "namespace", "range"),
        ("[controller]\neps_r = 'x'", "controller.eps_r", "type"),
        ("robots = 3", "robots", "type"),
        ("[backend]\nnamespaces = 'tb3_0'", "backend.namespaces", "type"),
        ("[backend]\nnamespaces = ['tb3-0']", "backend.namespaces[0]", "range"),
        ("[robots]\ncount = 2\n[backend]\noffsets = [[0.0, 0.0]]", "backend.offsets", "range"),
    ]
    return cases


CASES = _cases()


def test_the_generated_cases_cover_every_field_of_every_table():
    covered = {where for _, where, _ in CASES}
    for table, cls in TABLES.items():
        for f in dataclasses.fields(cls):
            assert any(w.startswith(f"{table}.{f.name}") for w in covered), f"{table}.{f.name}"
    assert all(name in covered for name in TOP)
    assert len(CASES) > 80


@pytest.mark.parametrize("text, where, what", CASES, ids=[f"{w}-{k}" for _, w, k in CASES])
def test_a_bad_value_names_the_field(text, where, what):
    with pytest.raises(S.ScenarioError) as info:
        S.parse_scenario(text)
    assert where in str(info.value), (what, str(info.value))


@pytest.mark.parametrize("text, where, what", CASES[::3], ids=[f"{w}-{k}" for _, w, k in CASES[::3]])
def test_the_launcher_starts_nothing_on_a_bad_value(tmp_path, monkeypatch, capsys, text, where, what):
    from launch import cli as launch_main, processes

    def no_spawn(*_a, **_k):
        raise AssertionError("a process was started for an invalid scenario")

    monkeypatch.setattr(processes, "spawn", no_spawn)
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert launch_main.main([str(path), "--out", str(tmp_path / "run"), "--no-warmup"]) == 2
    assert where in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


# -- defaults: one source (the dataclasses); the parser and the module docstring agree with it
def _documented_defaults() -> dict[tuple[str, str], str]:
    """(table, key) -> the default text written in protocol.scenario's docstring."""
    out, table = {}, ""
    for line in S.__doc__.splitlines():
        text = line.strip()
        head = text.split("#")[0].strip()
        if head.startswith("[") and head.endswith("]") and not head.startswith("[["):
            table = head.strip("[]")
        elif text.startswith("[["):
            table = "events"
        elif "=" in text and not text.startswith("#") and table != "events" and table != "controller":
            key, _, rest = text.partition("=")
            out[(table, key.strip())] = rest.split("#")[0].strip()
    return out


def _as_documented(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    return repr(value)


def test_the_parser_gives_the_dataclass_defaults_for_an_empty_file():
    sc = S.parse_scenario("")
    for table, cls in TABLES.items():
        assert getattr(sc, table) == cls(), table
    for name in TOP:
        default = next(f for f in dataclasses.fields(S.Scenario) if f.name == name).default
        assert getattr(sc, name) == default, name


def test_the_docstring_documents_the_dataclass_defaults():
    documented = _documented_defaults()
    checked = 0
    for table, cls in {"": S.Scenario, **TABLES}.items():
        for f in dataclasses.fields(cls):
            if (table, f.name) not in documented or f.default is dataclasses.MISSING:
                continue
            text = documented[(table, f.name)]
            if text.startswith(("pi", "[")):
                continue   # symbolic (pi/3) or a shape, not a value
            assert text == _as_documented(f.default), f"{table or 'top'}.{f.name}: docstring {text}"
            checked += 1
    assert checked >= 20, checked
    fields = {(t, f.name) for t, cls in {"": S.Scenario, **TABLES}.items() for f in dataclasses.fields(cls)}
    fields |= {("", "controller")}   # the mode, kept beside the [controller] table
    assert set(documented) <= fields, sorted(set(documented) - fields)
