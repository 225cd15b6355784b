"""Bad config files and CLI values (issue 16): a valid Config or one ConfigError line,
never another exception; the CLI exits non-zero with one ``Error:`` line, no traceback.

No fleet and no simulation starts: CLI cases are only those ``load_config`` (or click's
own option parsing) refuses, checked before invoking.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from swarmctl.cli import cli
from swarmctl.config import Config, ConfigError, load_config, parse_overrides
from tests.conftest import PAPER_YAML
from tests.fuzz_support import record, report

FUZZ = settings(max_examples=60, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow])  # fmt: skip
RAW = yaml.safe_load(PAPER_YAML.read_text())
PATHS = [(s, k) for s, sec in RAW.items() if isinstance(sec, dict) for k in sec]
HOSTILE = [math.nan, math.inf, -math.inf, 1e308, -1.0, 0, -(2**70), "abc", "", None, True,
           [], [1, 2], {"a": 1}, "\xed\xb3\xbf"]  # fmt: skip
_json = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=10),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner,
                                                                   max_size=4),
    max_leaves=15,
)  # fmt: skip


@pytest.fixture(scope="module", autouse=True)
def _totals():
    yield
    print("\n" + report("config"))


def load_text(text: str | bytes) -> tuple[Config | None, str]:
    """(config, '') or (None, the one-line error); any other exception fails the test."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "c.yaml"
        path.write_bytes(text if isinstance(text, bytes) else text.encode("utf-8", "replace"))
        try:
            return load_config(path), ""
        except ConfigError as err:
            message = str(err)
    assert message and "\n" not in message and "Traceback" not in message, message
    return None, message


@st.composite
def documents(draw: st.DrawFn) -> str | bytes:
    """The paper config with hostile values at real keys and unknown keys, or any nested
    document, or bytes that are not YAML (or not UTF-8) at all."""
    how = draw(st.sampled_from(["real keys", "real keys", "any document", "bytes"]))
    if how == "bytes":
        return draw(st.binary(max_size=200))
    if how == "any document":
        return yaml.safe_dump(draw(_json), allow_unicode=True)
    raw = {s: dict(v) if isinstance(v, dict) else v for s, v in RAW.items()}
    for section, key in draw(st.lists(st.sampled_from(PATHS), min_size=1, max_size=3)):
        raw[section][key] = draw(st.sampled_from(HOSTILE) | _json)
    if draw(st.booleans()):
        raw[draw(st.sampled_from(list(raw)))] = draw(_json)  # a section that is not a mapping
    if draw(st.booleans()):
        raw["sim"][draw(st.text(min_size=1, max_size=8))] = 1  # an unknown key
    return yaml.safe_dump(raw, allow_unicode=True)


@FUZZ
@given(documents())
def test_any_config_document_loads_or_is_one_error_line(text):
    config, error = load_text(text)
    assert (config is None) != (error == "")
    if config is not None:  # what was taken is usable: finite, positive where it must be
        p = config.vf_params()
        assert math.isfinite(p.s_max) and p.s_max > 0 and p.dt > 0, p
    record("config files", {"inputs": 1, "refused": config is None, "loaded": config is not None})


@FUZZ
@given(
    st.sampled_from(PATHS),
    st.sampled_from(["nan", ".nan", "1e400", "-1e400", "-1", "0", "abc", "[1, 2]", "{a: 1}",
                     "null", "", "'", "\udcff", "\x00", "1e308", "-9" * 30])
    | st.text(max_size=12),
)  # fmt: skip
def test_hostile_set_values_are_one_error_line(path, value):
    """``--set section.key=value``: refused with one line, at load time and by the CLI."""
    item = f"{path[0]}.{path[1]}={value}"
    try:
        config = load_config(PAPER_YAML, parse_overrides([item]))
    except ConfigError as err:
        assert "\n" not in str(err) and str(err), err
        config = None
    assume(config is None)  # a value that is valid would run a simulation: not here
    result = CliRunner().invoke(cli, ["simulate", "--config", str(PAPER_YAML), "--set", item])
    assert result.exit_code == 2, (item, result.output, result.exception)
    errors = [line for line in result.output.splitlines() if line.startswith("Error:")]
    assert len(errors) == 1 and "Traceback" not in result.output, result.output
    record("config --set", {"inputs": 1, "exit 2": 1})


OPTIONS = {
    "launch --count": lambda v: ["launch", "--count", v],
    "launch --first-id": lambda v: ["launch", "--count", "2", "--first-id", v],
    "launch --processes": lambda v: ["launch", "--count", "2", "--processes", v],
    "launch --base-port": lambda v: ["launch", "--count", "2", "--base-port", v],
    "agent --id": lambda v: ["agent", "--id", v, "--vehicle", "fake:"],
}
BAD_NUMBERS = ["nan", "-1", "1e400", "inf", "abc", "", "0x10", "1.5", "99999999999999999999",
               "2147483648", "\udcff", "-0.0"]  # fmt: skip


@pytest.mark.parametrize("option", list(OPTIONS))
def test_hostile_numbers_in_options_are_refused(option):
    """Numbers click parses (IntRange): every bad one exits 2 with one error line, before
    anything opens a session or a vehicle."""
    tried = 0
    for value in BAD_NUMBERS:
        result = CliRunner().invoke(cli, OPTIONS[option](value))
        assert result.exit_code == 2, (option, value, result.output, result.exception)
        assert "Error:" in result.output and "Traceback" not in result.output, result.output
        tried += 1
    record("config CLI options", {"inputs": tried, "exit 2": tried})
