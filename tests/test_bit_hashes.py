"""The committed bit hashes: each case's digest is its own and CHANGELOG.md names it."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FILE = ROOT / "results" / "bench" / "bit_hashes.json"


def _bit_hashes():
    spec = importlib.util.spec_from_file_location("bit_hashes", ROOT / "bench" / "bit_hashes.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_committed_digest_is_its_leaves_and_in_the_changelog():
    bit_hashes = _bit_hashes()
    expected = json.loads(FILE.read_text())
    assert set(expected) == {"platform", *bit_hashes.CASES}
    for name, hashes in expected.items():
        if name != "platform":
            assert hashes["digest"] == bit_hashes.digest(hashes), name
    assert bit_hashes.undocumented(expected, (ROOT / "CHANGELOG.md").read_text()) == []


def test_an_unnamed_digest_is_found():
    bit_hashes = _bit_hashes()
    hashes = {"a": "01", "b": "02"}
    record = {"platform": {}, "case": {**hashes, "digest": bit_hashes.digest(hashes)}}
    assert bit_hashes.undocumented(record, "no digest here") == ["case"]
    assert bit_hashes.undocumented(record, f"case {bit_hashes.digest(hashes)}") == []
    assert bit_hashes.digest({**hashes, "b": "03"}) != bit_hashes.digest(hashes)


@pytest.mark.slow
def test_this_code_gives_the_committed_hashes():
    """Fails when a preset's results move (on the platform the file names)."""
    bit_hashes = _bit_hashes()
    expected = json.loads(FILE.read_text())
    if expected["platform"] != bit_hashes.platform():
        pytest.skip(f"the file was made on {expected['platform']}")
    assert bit_hashes.main(["--check", str(FILE)]) == 0
