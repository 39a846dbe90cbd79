"""The step loop against an in-memory link: rejection reasons, fallbacks, determinism."""

from __future__ import annotations

import numpy as np

from protocol.codec import encode
from protocol.messages import Command
from protocol.scenario import parse_scenario
from world.record import RunWriter, read_record
from world.stepping import Stepper

from tests.support import FakeClock, FakeLink, coast  # noqa: F401


def run(tmp_path, answer, body="", name="run", top=""):
    sc = parse_scenario('name = "u"\nseed = 2\nduration = 0.5\n' + top + '[robots]\ncount = 2\n'
                        '[world]\ncommand_timeout = 0.05\n' + body)
    clock = FakeClock()
    link = FakeLink(sc.network.namespace, sc.robots.count, answer, clock)
    w = RunWriter(tmp_path / name, "x = 1\n")
    st = Stepper(sc, link, w, wait_agents=1.0, clock=clock)
    completed = st.run()
    w.metrics(st.metrics(completed))
    w.close()
    return read_record(tmp_path / name), link


def test_commands_are_applied_and_the_run_is_reproducible(tmp_path):
    a, _ = run(tmp_path, coast, name="a")
    b, _ = run(tmp_path, coast, name="b")
    assert a.completed_steps == 5 and not a.fallback.any()
    assert np.all(a.applied[:-1, :, 0] == 0.1)
    assert np.array_equal(a.states, b.states)
    phases = a.metrics["step_phases_ms_median"]      # where the world's step goes, per phase
    assert list(phases) == ["observations", "record", "commands", "integration"]
    assert all(v >= 0 for v in phases.values())
    assert sum(phases.values()) <= a.metrics["wall_per_step_ms_median"] * 4 + 1e-9


def test_duplicate_future_and_stale_commands_are_rejected_and_counted(tmp_path):
    def noisy(obs):
        key = f"formation/agent/{obs.agent_id}/cmd"
        good = encode(Command(obs.agent_id, obs.step, 0.1, 0.0))
        return [(key, encode(Command(obs.agent_id, obs.step + 1, 9.0, 9.0))),   # future
                (key, encode(Command(obs.agent_id, max(0, obs.step - 1) if obs.step else 99, 9.0, 9.0))),
                (key, good), (key, good)]                                        # duplicate
    rec, _ = run(tmp_path, noisy)
    r = rec.metrics["rejected"]
    # what is left in the queue once a step has all its commands is judged at the next step
    assert r["future_step"] >= 5 and r["stale_step"] >= 4 and r["duplicate"] >= 1
    assert sum(r.values()) <= 30
    assert np.all(rec.applied[:-1, :, 0] == 0.1) and not rec.fallback.any()


def test_a_silent_agent_times_out_and_the_noise_stream_does_not_depend_on_it(tmp_path):
    only0 = lambda obs: coast(obs) if obs.agent_id == 0 else []  # noqa: E731
    rec, _ = run(tmp_path, only0, name="one")
    full, _ = run(tmp_path, coast, name="two")
    assert rec.fallback[:-1, 1].all() and not rec.fallback[:, 0].any()
    assert rec.metrics["timeouts"] == 5 and rec.metrics["fallbacks"] == 5
    # robot 0 got the same commands in both runs and the noise is drawn the same way
    assert np.array_equal(rec.states[:, 0], full.states[:, 0])


def test_scheduled_formation_change_publishes_version_plus_one(tmp_path):
    rec, link = run(tmp_path, coast, '[[events]]\nt = 0.2\nformation = { shape = "line", spacing = 3.0, '
                                     'use_reference = false, slots = "by_id" }\n')
    assert [f.version for f in link.formations] == [0, 1]
    assert link.formations[1].deltas[0][1] == 3.0 and link.formations[1].use_reference is False
    assert rec.formation_version.tolist() == [0, 0, 1, 1, 1, 1]


def test_stop_when_formed_ends_the_run_at_the_first_formed_step(tmp_path):
    body = ('stop_when_formed = true\n[robots]\ncount = 2\ninitial = [[0.0, 0.0, 0.0, 1.0], [5.0, 0.0, 0.0, 1.0]]\n'
            '[world]\ncommand_timeout = 0.05\n')
    sc_text = 'name = "u"\nseed = 2\nduration = 0.5\n' + body
    sc = parse_scenario(sc_text)
    clock = FakeClock()
    link = FakeLink(sc.network.namespace, 2, coast, clock)
    w = RunWriter(tmp_path / "f", "x = 1\n")
    st = Stepper(sc, link, w, wait_agents=1.0, clock=clock)
    assert st.run() is True
    w.metrics(st.metrics(True))
    w.close()
    rec = read_record(tmp_path / "f")
    assert rec.completed_steps == 0 and rec.metrics["time_to_formation"] == 0.0


def test_realtime_uses_the_newest_command_and_counts_deadline_misses(tmp_path):
    def late(obs):  # robot 1 answers every other step only
        if obs.agent_id == 1 and obs.step % 2:
            return []
        return coast(obs)
    rec, _ = run(tmp_path, late, top='stepping = "realtime"\n')
    assert rec.completed_steps == 5
    assert rec.metrics["deadline_misses"] == 2 and rec.metrics["fallbacks"] == 0
    assert np.all(rec.applied[:-1, 1, 0] == 0.1)  # the held command is within max_command_age
