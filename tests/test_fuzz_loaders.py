"""Fuzzing the loaders of outside input: the URDF reader and the TOML configs (the file, the
[controller] table, the [plant] table, [stability] and [experiment]). No input may crash
them: a rejection is a ModelError whose message is one line, anything else is a finding.

The inputs are mutations of the shipped arm's files (every attribute value, TOML value or
line may be replaced, dropped or duplicated), so that they get past the first check and reach
the deep ones, plus unstructured text. The budget is bounded (`max_examples`, a deadline) so
the suite stays fast; `TVUDE_FUZZ_EXAMPLES=5000` runs more."""

from __future__ import annotations

import math
import os
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from tvude.codegen.errors import ModelError
from tvude.codegen.model import load_robot

ROBOTS = Path(__file__).resolve().parents[1] / "codegen" / "robots"
URDF = (ROBOTS / "default_arm.urdf").read_text()
TOML = (ROBOTS / "default_arm.toml").read_text()
BUDGET = settings(max_examples=int(os.environ.get("TVUDE_FUZZ_EXAMPLES", 150)),
                  deadline=10_000, suppress_health_check=[HealthCheck.too_slow,
                                                        HealthCheck.function_scoped_fixture])

# the values that break parsers: not numbers, not finite, huge, negative, empty, wrong arity
NASTY = st.sampled_from(["", " ", "nan", "NaN", "inf", "-inf", "1e308", "-1e308", "1e-320",
                         "0", "-0", "-1", "1e400", "0x10", "1 2", "1 2 3 4", "0 0 0",
                         "1,2,3", "abc", "é", "\x00", "1" * 400])
TEXT_VALUE = st.one_of(NASTY, st.text(max_size=12),
                       st.floats(allow_nan=True, allow_infinity=True).map(repr))


def _one_line_model_error(fn, *args, **kwargs):
    """Run a loader: it returns, or raises a ModelError of one non-empty line."""
    try:
        return fn(*args, **kwargs)
    except ModelError as exc:
        msg = str(exc)
        assert msg.strip() and "\n" not in msg, f"not one line: {msg!r}"
        return None


# -- the URDF ---------------------------------------------------------------------------------

ATTR = re.compile(r'="([^"]*)"')
ATTR_SPANS = [m.span(1) for m in ATTR.finditer(URDF)]


@st.composite
def mutated_urdf(draw) -> str:
    text = URDF
    picks = draw(st.lists(st.integers(0, len(ATTR_SPANS) - 1), min_size=1, max_size=4,
                          unique=True))
    for i in sorted(picks, reverse=True):  # from the end: the earlier spans stay valid
        a, b = ATTR_SPANS[i]
        value = draw(TEXT_VALUE).replace('"', "'").replace("<", "").replace("&", "")
        text = text[:a] + value + text[b:]
    lines = text.splitlines()
    for _ in range(draw(st.integers(0, 2))):
        i = draw(st.integers(0, len(lines) - 1))
        op = draw(st.sampled_from(["drop", "dup"]))
        lines[i:i + 1] = [] if op == "drop" else [lines[i], lines[i]]
    return "\n".join(lines)


def _load_urdf(tmp_path: Path, text: str, config: str | None = None):
    path = tmp_path / "arm.urdf"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    cfg = None
    if config is not None:
        cfg = tmp_path / "arm.toml"
        cfg.write_text(config, encoding="utf-8", errors="surrogatepass")
    return _one_line_model_error(load_robot, path, config=cfg)


@BUDGET
@given(text=mutated_urdf())
def test_fuzz_urdf_mutated(tmp_path_factory, text):
    robot = _load_urdf(tmp_path_factory.mktemp("u"), text)
    if robot is not None:  # accepted: then the model is usable
        M = np.asarray(robot.M(np.zeros(robot.n)), dtype=float)
        assert M.shape == (robot.n, robot.n) and np.all(np.isfinite(M))


@BUDGET
@given(text=st.one_of(st.text(max_size=200),
                      st.builds(lambda a, b: URDF[:a] + b, st.integers(0, len(URDF)),
                                st.text(max_size=20))))
def test_fuzz_urdf_unstructured(tmp_path_factory, text):
    _load_urdf(tmp_path_factory.mktemp("u"), text)


def test_urdf_not_utf8_is_one_line(tmp_path):
    path = tmp_path / "arm.urdf"
    path.write_bytes(b"<robot>\xff\xfe</robot>")
    with pytest.raises(ModelError, match="not a UTF-8 text file"):
        load_robot(path)


# -- the TOML config --------------------------------------------------------------------------

TOML_SPANS = [m.span(1) for m in re.finditer(r"^\s*[\w.]+\s*=\s*(.+?)\s*(?:#.*)?$", TOML,
                                              re.MULTILINE)]
TOML_VALUE = st.recursive(
    st.one_of(st.integers(-2**63, 2**63 - 1), st.floats(allow_nan=True, allow_infinity=True),
              st.booleans(), st.text(max_size=8)),
    lambda inner: st.one_of(st.lists(inner, max_size=8),
                            st.dictionaries(st.text(min_size=1, max_size=6), inner, max_size=3)),
    max_leaves=10)


def _toml_literal(v) -> str:
    """A Python value as TOML source (tomllib reads it back as `v`)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) \
            else repr(v)
    if isinstance(v, str):
        return '"' + v.encode("unicode_escape").decode("ascii").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_literal(x) for x in v) + "]"
    return "{" + ", ".join(f'"{k.encode("unicode_escape").decode("ascii")}" = '
                           f"{_toml_literal(x)}" for k, x in v.items()) + "}"


@st.composite
def mutated_toml(draw) -> str:
    text = TOML
    picks = draw(st.lists(st.integers(0, len(TOML_SPANS) - 1), min_size=1, max_size=3,
                          unique=True))
    for i in sorted(picks, reverse=True):
        a, b = TOML_SPANS[i]
        text = text[:a] + _toml_literal(draw(TOML_VALUE)) + text[b:]
    lines = text.splitlines()
    for _ in range(draw(st.integers(0, 2))):
        i = draw(st.integers(0, len(lines) - 1))
        lines[i:i + 1] = draw(st.sampled_from([[], [lines[i], lines[i]],
                                               ["[plant]", "mass_scale = 1.0"],
                                               ["[controller]", "kappa = 1e9"],
                                               ["[stability]", "delay_steps = 99"]]))
    return "\n".join(lines)


def _use_config(robot):
    """What reads the config's tables beyond the loader: the stability settings, the
    controller's parameters, the plant's values, the bus, the experiment's poses."""
    from tvude.codegen.bus import bus_definition
    from tvude.codegen.gains import stability_settings
    from tvude.codegen.params import controller_params
    from tvude.fmu.plant import plant_values
    from tvude.host.sim.bench import Settings, experiment_defaults

    stab = stability_settings(robot)
    controller_params(robot)
    plant_values(robot)
    bus_definition(robot, stab.rate)
    experiment_defaults(robot, Settings())


def _derive(robot):
    from tvude.codegen.gains import controller_gains, stability_settings

    controller_gains(robot, stability_settings(robot))


@BUDGET
@given(config=mutated_toml())
def test_fuzz_toml_mutated(tmp_path_factory, config):
    robot = _load_urdf(tmp_path_factory.mktemp("t"), URDF, config)
    if robot is not None:
        _one_line_model_error(_use_config, robot)


@settings(BUDGET, max_examples=15, deadline=60_000)  # a derivation takes a second or two
@given(config=mutated_toml())
def test_fuzz_toml_mutated_gains_derived(tmp_path_factory, config):
    robot = _load_urdf(tmp_path_factory.mktemp("t"), URDF, config)
    if robot is not None:
        _one_line_model_error(_derive, robot)


@BUDGET
@given(table=st.dictionaries(
    st.one_of(st.sampled_from(["T", "rate", "k", "eta", "kappa", "kappa_max", "lam", "sigma",
                               "kp", "kd", "fc", "eps", "phi_abs", "warm_start", "tau_max",
                               "gain_form"]), st.text(max_size=6)),
    TOML_VALUE, max_size=4))
def test_fuzz_controller_table(table, default_arm):
    from tvude.codegen.params import controller_params

    p = _one_line_model_error(controller_params, default_arm, table)
    if p is not None:
        assert np.all(np.isfinite(p.vector))


@BUDGET
@given(table=st.dictionaries(
    st.one_of(st.sampled_from(["mass_scale", "inertia_scale", "com_shift_x", "armature",
                               "coulomb", "stribeck_velocity", "noise_q", "payload_mass",
                               "velocity_filter", "internal_step", "friction", "seed",
                               "delay_steps", "q0", "encoder_resolution"]),
              st.text(max_size=6)),
    TOML_VALUE, max_size=4))
def test_fuzz_plant_table(table, default_arm):
    from tvude.fmu.plant import plant_values

    values = _one_line_model_error(plant_values, default_arm, table)
    if values is not None:
        for v in values.values():
            assert np.all(np.isfinite(np.asarray(v, dtype=float)))


@BUDGET
@given(text=st.one_of(st.text(max_size=120),
                      st.builds(lambda a, b: TOML[:a] + b, st.integers(0, len(TOML)),
                                st.text(max_size=20))))
def test_fuzz_toml_unstructured(tmp_path_factory, text):
    _load_urdf(tmp_path_factory.mktemp("t"), URDF, text)


def test_toml_literal_round_trips():
    """The generator's own check: what it writes, tomllib reads back."""
    for v in (1, -2.5, True, "a\"b\\c\n", [1, [2.0, "x"]], {"k y": {"z": False}}):
        assert tomllib.loads(f"x = {_toml_literal(v)}")["x"] == v


# -- the findings, each with its minimal input -------------------------------------------------

def _config_with(tmp_path, section: str, line: str) -> Path:
    """The shipped TOML with `line` set in `section` (the key's old line removed)."""
    key = line.split("=")[0].strip()
    text = re.sub(rf"^{re.escape(key)}\s*=.*$", "", TOML, flags=re.MULTILINE)
    text = text.replace(f"[{section}]", f"[{section}]\n{line}", 1) if f"[{section}]" in text \
        else text + f"\n[{section}]\n{line}\n"
    path = tmp_path / "arm.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("section, line, message", [
    ("stability", "payloads = 0", "payloads = 0 must be a list of masses"),
    ("experiment", "joints_shown = 0", "joints_shown = 0 must be a list of joint names"),
    ("experiment", "q0 = 'abc'", "q0 must be 6 finite joint angles"),
    ("experiment", "displacement = {a = 1}", "displacement must be 3 finite numbers"),
    ("controller", "T = [1]", "[controller]: T has 1 values, expected one number"),
])
def test_found_config_values_of_the_wrong_type(tmp_path, section, line, message):
    robot = load_robot(None, config=_config_with(tmp_path, section, line))
    with pytest.raises(ModelError) as exc:
        _use_config(robot)
    assert message in str(exc.value) and "\n" not in str(exc.value)


def test_found_toml_not_utf8_is_one_line(tmp_path):
    """Found by tools/fuzz_atheris.py toml: one byte 0xc2 (a lead byte without its
    continuation) made tomllib's UnicodeDecodeError escape."""
    path = tmp_path / "arm.toml"
    path.write_bytes(b"a = 1 # \xc2\n")
    with pytest.raises(ModelError, match="not a UTF-8 text file"):
        load_robot(None, config=path)


def test_found_newline_in_a_key_stays_one_line(default_arm):
    from tvude.fmu.plant import plant_values

    with pytest.raises(ModelError) as exc:
        plant_values(default_arm, {"\n": []})
    assert str(exc.value).startswith("[plant]: unknown key '\\n'")
    assert "\n" not in str(exc.value)


def test_found_newline_in_a_urdf_name_stays_one_line(tmp_path):
    text = URDF.replace('<child link="shoulder_link"/>', '<child link="a&#10;b"/>', 1)
    with pytest.raises(ModelError) as exc:
        _load_urdf_raw(tmp_path, text)
    assert "\n" not in str(exc.value) and "a\\nb" in str(exc.value)


def _load_urdf_raw(tmp_path, text):
    path = tmp_path / "arm.urdf"
    path.write_text(text)
    return load_robot(path, config=ROBOTS / "default_arm.toml")
