"""The Python packages ship the repository's licence texts.

An sdist or wheel carries only files from its own directory, so each package keeps
copies of the root LICENSE files; this test fails when a copy drifts from the root or
pyproject.toml stops listing it. (That the built archives contain them was checked by
building; see the README's Python section.)
"""

from pathlib import Path

import pytest

# Python 3.10 (the floor) has no TOML reader in the standard library.
tomllib = pytest.importorskip("tomllib")

ROOT = Path(__file__).resolve().parents[3]
LICENSES = ["LICENSE-MIT", "LICENSE-APACHE"]


@pytest.mark.parametrize("package", ["clients/python", "clients/python-embedded", "clients/python-server"])
def test_license_files_are_the_roots_and_declared(package):
    pkg = ROOT / package
    for name in LICENSES:
        assert (pkg / name).read_bytes() == (ROOT / name).read_bytes(), f"{package}/{name}"
    project = tomllib.loads((pkg / "pyproject.toml").read_text())["project"]
    assert project["license"] == "MIT OR Apache-2.0"
    assert sorted(project["license-files"]) == sorted(LICENSES)
