"""The flight-parameter registry (icd.flight_params): what the builds read, what the docs list,
what a profile may give."""
from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest

from fsw_under_test.clock_fit import FitConfig
from harness.profile import ProfileError, parse_profile
from icd.flight_params import FLIGHT_PARAMS, markdown

ROOT = Path(__file__).resolve().parent.parent
HEAD = '[run]\nname = "fp"\nduration_s = 10\n[fsw_params]\n'


def _names_the_builds_read() -> set[str]:
    """Every parameter name the FSW source reads from its params dict, found in the source itself."""
    pattern = re.compile(r"""\b(?:params|p)(?:\.get\(|\[)\s*"([a-z0-9_]+)"|"([a-z0-9_]+)"\s+in\s+(?:params|p)\b""")
    names = set()
    for source in (ROOT / "fsw_under_test").rglob("*.py"):
        for match in pattern.finditer(source.read_text()):
            names.add(match.group(1) or match.group(2))
    return names | {f.name for f in dataclasses.fields(FitConfig)}     # ours: every FitConfig field by name


def test_every_parameter_a_build_reads_is_registered():
    read = _names_the_builds_read()
    assert len(read) > 30 and read <= set(FLIGHT_PARAMS), read - set(FLIGHT_PARAMS)


def test_the_docs_list_exactly_the_registry():
    assert (ROOT / "docs" / "FLIGHT_PARAMS.md").read_text() == markdown()


@pytest.mark.parametrize("line, message", [
    ("gyro_misalignement_arcsec = [0, 0, 0, 0, 0, 0, 0, 0]", "did you mean 'gyro_misalignment_arcsec'?"),
    ("gyro_scale_factor_ppm = [1, 2]", "'gyro_scale_factor_ppm': 4 value(s) expected, got 2"),
    ("trk_latency_s = [0.1, 0.1]", "'trk_latency_s': 1 value(s) expected, got 2"),
])
def test_a_profile_with_a_wrong_flight_parameter_is_refused_naming_it(line, message):
    with pytest.raises(ProfileError, match=re.escape(message)) as caught:
        parse_profile(HEAD + line + "\n", "fp.toml")
    assert "fp.toml" in str(caught.value) and "fsw_params" in str(caught.value)


def test_your_own_fsw_s_parameters_pass_through():
    profile = parse_profile(HEAD + "x_loop_gain = 0.25\nx_table = [1, 2, 3]\ntrk_latency_s = 0.1\n")
    assert profile.fsw_params == {"x_loop_gain": 0.25, "x_table": [1, 2, 3], "trk_latency_s": 0.1}
