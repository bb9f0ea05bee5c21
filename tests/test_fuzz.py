"""Property-based fuzzing of every loader and command-line option (issue 14), a fast subset.

The long run (>= 10,000 inputs, with counts) is `python benchmarks/fuzz.py`; both use
tests/fuzz_harness.py: invalid inputs must be refused with ashita's own one-line errors, no input
may raise anything else or hang.
"""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import fuzz_harness as fz

FAST = settings(
    max_examples=25,
    deadline=None,
    database=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
FORMATS = sorted(fz.BASES)


def test_base_documents_are_valid(tmp_path):
    for fmt in FORMATS:
        fz.check_loader(fmt, "base", fz.dump(fz.BASES[fmt]()), invalid=False)


@pytest.mark.parametrize("fmt", FORMATS)
@FAST
@given(data=st.data())
def test_invalid_documents_are_refused(fmt, data):
    label, text = data.draw(fz.invalid_document(fmt))
    fz.check_loader(fmt, label, text, invalid=True)


@pytest.mark.parametrize("fmt", FORMATS)
@FAST
@given(data=st.data())
def test_arbitrary_documents_never_crash(fmt, data):
    label, text = data.draw(fz.arbitrary_document(fmt))
    fz.check_loader(fmt, label, text, invalid=False)


@FAST
@given(case=fz.invalid_features())
def test_invalid_features_files_are_refused(case):
    fz.check_features(*case)


@FAST
@given(case=fz.invalid_conceptgraphs())
def test_invalid_conceptgraphs_maps_are_refused(case):
    fz.check_conceptgraphs(*case)


@settings(FAST, max_examples=60)
@given(case=fz.command_line())
def test_command_lines_fail_cleanly(case):
    argv, invalid = case
    fz.check_command(argv, invalid)


@pytest.mark.parametrize("fmt", ["scene", "hierarchy", "scene_graph", "hib_problem"])
@settings(FAST, max_examples=10)
@given(data=st.data())
def test_commands_refuse_invalid_files(fmt, data):
    label, text = data.draw(fz.invalid_document(fmt))
    fz.check_file_command(fmt, label, text)
