"""The co-simulation's loop in C against its oracle, the same loop in Python: the same bits.

Both drive the same plant FMU (its fmi2 functions) and the same generated core; the C loop
(host/sim/templates/tvude_cosim.c) must make the same calls in the same order with the same
values, so every logged signal, the status words and the plant's time must be equal to the
last bit — over the three scenarios and controllers, several rates and delays, plant events
(the payload, the tip wrench, several at one step, one never due), progress reports, and the
two ways a run fails (an event the plant refuses, a step it refuses)."""

from __future__ import annotations

import numpy as np
import pytest
from tvude.codegen.errors import ModelError
from tvude.host.sim import cosim
from tvude.host.sim.bench import Settings, prepare, run_one, run_setup
from tvude.host.sim.cosim import Event, simulate
from tvude.host.sim.plant_fmu import PlantError, PlantFMU

SCENARIOS = ("free", "static", "transient")
CONTROLLERS = ("pd", "ude", "tvude")
CONFIGS = [(1000, 1), (250, 0), (2000, 3)]  # (rate Hz, delay steps)
SHORT = dict(settle=0.1, duration=1.2, move_time=1.0, release_at=0.5)


@pytest.fixture(scope="module")
def benches(default_arm, tmp_path_factory):
    work = tmp_path_factory.mktemp("engines")
    return {(rate, delay): prepare(default_arm, list(SCENARIOS), list(CONTROLLERS),
                                   Settings(rate=rate, delay_steps=delay, **SHORT),
                                   work / f"{rate}-{delay}")
            for rate, delay in CONFIGS}


def assert_same(a, b):
    assert a.signals.keys() == b.signals.keys()
    for name in a.signals:
        assert a.signals[name].shape == b.signals[name].shape, name
        # equal to the bit (NaN nowhere: a NaN would fail this too)
        assert np.array_equal(a.signals[name], b.signals[name]), name
    assert np.array_equal(a.status, b.status)
    assert np.array_equal(a.t, b.t)


@pytest.mark.parametrize("config", CONFIGS, ids=lambda c: f"{c[0]}Hz-delay{c[1]}")
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_c_loop_gives_the_python_loops_bits(benches, config, scenario):
    bench = benches[config]
    for controller in CONTROLLERS:
        ref = run_one(bench, scenario, controller, engine="python")
        fast = run_one(bench, scenario, controller, engine="c")
        assert_same(ref, fast)
        assert np.abs(fast.signals["q"]).max() > 0.1  # a real run, not zeros on both sides
    if scenario == "transient":  # the release happened, in both
        assert not np.array_equal(ref.signals["d"][0], ref.signals["d"][-1])


def _plant(bench, scenario="free"):
    sp, _, _, plant_params = run_setup(bench, scenario)
    plant = PlantFMU(bench.fmu, plant_params, step=1.0 / bench.settings.rate)
    plant.set_input("payload_attached", True)
    return sp, plant


def _both(bench, events, controller="tvude", progress=False):
    """The run by each engine from a fresh plant, with the progress reports; and the plant's
    time at the end."""
    out = {}
    for engine in cosim.ENGINES:
        sp, plant = _plant(bench)
        reports: list[float] = []
        with plant:
            run = simulate(bench.lib, plant, controller, sp, bench.params_for(controller).vector,
                           events, reports.append if progress else None, engine=engine)
            out[engine] = (run, reports, plant.time)
    return out


def test_events_wrench_payload_same_step_and_never_due(benches):
    bench = benches[(1000, 1)]
    events = [Event(0.3, "wrench_fx", 40.0), Event(0.3, "wrench_mz", -3.0),
              Event(0.3 + 1e-13, "wrench_fz", 25.0),  # within the 1e-12 s of the check
              Event(0.45, "wrench_fx", 0.0), Event(0.6, "payload_attached", False),
              Event(0.61, "wrench_fy", 5.0),
              Event(99.0, "wrench_fy", 500.0)]  # never due: not applied by either
    got = _both(bench, list(reversed(events)), progress=True)  # simulate sorts them
    (ref, ref_reports, ref_t), (fast, fast_reports, fast_t) = got["python"], got["c"]
    assert_same(ref, fast)
    assert ref_reports == fast_reports and len(ref_reports) > 50 and ref_reports[-1] == 1.0
    assert ref_t == fast_t
    # the events acted: the disturbance the plant reports jumps at the wrench's step
    quiet = _both(bench, [])["c"][0]
    k = int(round(0.3 * bench.settings.rate))
    assert np.array_equal(quiet.signals["d"][:k], fast.signals["d"][:k])
    assert not np.array_equal(quiet.signals["d"][k + 1], fast.signals["d"][k + 1])


def _refusals(bench, events, error) -> list[str]:
    """Each engine's message when the plant refuses `events` (a fresh plant each), raising
    `error`."""
    messages = []
    for engine in cosim.ENGINES:
        sp, plant = _plant(bench)
        with plant, pytest.raises(error) as err:
            simulate(bench.lib, plant, "pd", sp, bench.params.vector, events, engine=engine)
        messages.append(str(err.value))
    return messages


def test_a_refused_event_fails_both_alike(benches):
    # a parameter: the FMU refuses it after initialisation
    messages = _refusals(benches[(1000, 1)], [Event(0.2, "seed", 7)], PlantError)
    assert messages[0] == messages[1]
    assert "seed" in messages[0]


def test_a_refused_step_fails_both_alike(benches):
    # the state overflows within the step
    messages = _refusals(benches[(1000, 1)], [Event(0.25, "wrench_fx", 1e300)], ModelError)
    assert messages[0] == messages[1]
    assert messages[0].startswith("t = 0.25 s: the plant refused the step: the state became")


def test_the_loop_source_is_deterministic_and_names_itself():
    from tvude.codegen import __version__
    from tvude.host.sim.cosim_loop import CLoop, sources

    a, b = sources(), sources()
    assert a == b
    head = a["tvude_cosim.c"].splitlines()[0]
    assert f"tvude {__version__}" in head and "host/sim/templates/tvude_cosim.c" in head
    assert "malloc" not in a["tvude_cosim.c"]
    CLoop.get()  # built with the host flags: -Wall -Wextra -Werror -pedantic


def test_the_default_engine_is_the_c_loop(benches, monkeypatch):
    bench = benches[(1000, 1)]

    def no_python(*_args):
        raise AssertionError("the default ran the Python loop")

    monkeypatch.setattr(cosim, "_python_loop", no_python)
    run = run_one(bench, "free", "tvude")
    assert np.isfinite(run.signals["q"]).all()
    with pytest.raises(ModelError, match="unknown co-simulation engine 'fortran'"):
        run_one(bench, "free", "tvude", engine="fortran")


def test_a_reused_plant_instance_starts_afresh(benches):
    """Closed PlantFMUs leave their instance, fmi2Reset, to the next one (host/sim/plant_fmu.py): a
    run after another with different parameters and events gives the first run's bits, and
    the messages of one instance's user do not reach the next one's log."""
    bench = benches[(1000, 1)]
    first = _both(bench, [])["c"][0]
    sp, plant = _plant(bench)
    with plant:
        kept = plant.fmu
    other = dict(run_setup(bench, "free")[3], seed=99, delay_steps=4, internal_step=2.5e-4)
    sp, _, _, _ = run_setup(bench, "free")
    with PlantFMU(bench.fmu, other, step=1e-3) as plant:
        assert plant.fmu is kept  # the instance the last one left, with other parameters
        plant.set_input("payload_attached", False)
        simulate(bench.lib, plant, "ude", sp, bench.params_for("ude").vector,
                 [Event(0.2, "wrench_fx", 30.0)])
        with pytest.raises(PlantError):
            plant.set_input("seed", 3)  # logged in this object's log
        assert "seed" in plant.last_message()
    again = _both(bench, [])["c"][0]
    assert_same(first, again)
    sp, plant = _plant(bench)
    with plant:
        assert plant.log == []


def test_c_loops_in_threads_give_the_sequential_bits(benches):
    """The C loop runs without the GIL (a ctypes call): runs in threads, each with its own
    plant instance and controller, give what they give one after the other."""
    from concurrent.futures import ThreadPoolExecutor

    bench = benches[(1000, 1)]
    jobs = [("free", "tvude"), ("transient", "ude"), ("static", "pd"), ("free", "ude")]
    alone = [run_one(bench, sc, c) for sc, c in jobs]
    with ThreadPoolExecutor(max_workers=len(jobs)) as pool:
        together = list(pool.map(lambda job: run_one(bench, *job), jobs))
    for a, b in zip(alone, together, strict=True):
        assert_same(a, b)
