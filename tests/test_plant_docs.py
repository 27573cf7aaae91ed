"""The coefficient table in docs/plant.md states the defaults the C core really uses."""
import pathlib
import re

import pytest

from mapless.plant.native import variables

DOC = pathlib.Path(__file__).resolve().parents[1] / "docs" / "plant.md"


def doc_rows():
    rows = {}
    for line in DOC.read_text().splitlines():
        m = re.match(r"\|\s*([A-Za-z_]+)\s*\|\s*(-?[0-9.]+)\s*\|", line)
        if m:
            rows[m.group(1)] = float(m.group(2))
    return rows


def test_every_documented_number_is_the_default():
    table = {v.name: v.start for v in variables()}
    rows = doc_rows()
    assert len(rows) >= 20
    for name, value in rows.items():
        assert table[name] == pytest.approx(value), name


def test_every_coefficient_is_documented():
    rows = doc_rows()
    text = DOC.read_text()
    for v in variables():
        if v.causality == "parameter" and v.name[0] in "XYN" or v.name in ("mass", "Iz"):
            assert v.name in rows or v.name in text, v.name
