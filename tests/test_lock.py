"""One lock: uv.lock agrees with pyproject.toml, and this environment holds exactly the lock's versions.

``./dev`` installs with ``uv sync --locked`` (which refuses a lock that
pyproject.toml has moved away from), using the uv that
``tools/uv-requirements.txt`` pins by hash; these tests fail on a change to
the dependencies that was not locked, on a uv that is not the pinned one, and
on a package in the environment that the lock does not name at that version.
"""

from __future__ import annotations

import importlib.metadata
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

from tests.system import REPO

PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))
LOCK = tomllib.loads((REPO / "uv.lock").read_text(encoding="utf-8"))
UV_REQUIREMENTS = (REPO / "tools" / "uv-requirements.txt").read_text(encoding="utf-8")
PROJECT = canonicalize_name(PYPROJECT["project"]["name"])


def _key(name: str, specifier: str, marker: str | None, extras: list[str]) -> tuple[str, str, str, tuple[str, ...]]:
    req = Requirement(f"{name}{'[' + ','.join(extras) + ']' if extras else ''}{specifier}")
    return (canonicalize_name(req.name), str(req.specifier), marker or "", tuple(sorted(req.extras)))


def _declared() -> set[tuple[str, str, str, tuple[str, ...]]]:
    project = PYPROJECT["project"]
    out = set()
    groups: list[tuple[str | None, list[str]]] = [(None, project["dependencies"])]
    groups += list(project.get("optional-dependencies", {}).items())
    for extra, reqs in groups:
        for text in reqs:
            req = Requirement(text)
            marker = f"extra == '{extra}'" if extra else ""
            out.add(_key(req.name, str(req.specifier), marker, sorted(req.extras)))
    return out


def _locked_root() -> dict[str, object]:
    roots = [p for p in LOCK["package"] if canonicalize_name(p["name"]) == PROJECT]
    assert len(roots) == 1
    root: dict[str, object] = roots[0]
    return root


def test_the_lock_records_what_pyproject_asks_for() -> None:
    metadata = _locked_root()["metadata"]
    assert isinstance(metadata, dict)
    locked = {
        _key(r["name"], r.get("specifier", ""), r.get("marker"), r.get("extras", [])) for r in metadata["requires-dist"]
    }
    assert locked == _declared(), "pyproject.toml and uv.lock disagree: run ./dev lock and commit uv.lock"
    assert set(metadata.get("provides-extras", [])) == set(PYPROJECT["project"].get("optional-dependencies", {}))


def test_every_locked_package_comes_from_the_package_index_with_hashes() -> None:
    for package in LOCK["package"]:
        if canonicalize_name(package["name"]) == PROJECT:
            continue
        assert package["source"] == {"registry": "https://pypi.org/simple"}, package["name"]
        files = [*package.get("wheels", []), *([package["sdist"]] if "sdist" in package else [])]
        assert files, package["name"]
        for f in files:
            assert f["url"].startswith("https://files.pythonhosted.org/"), f["url"]
            assert re.fullmatch(r"sha256:[0-9a-f]{64}", f["hash"]), f


def test_uv_is_pinned_once() -> None:
    pinned = re.search(r"^uv==([0-9.]+)", UV_REQUIREMENTS, re.M)
    assert pinned is not None
    assert PYPROJECT["tool"]["uv"]["required-version"] == f"=={pinned.group(1)}"
    hashes = re.findall(r"--hash=sha256:([0-9a-f]{64})", UV_REQUIREMENTS)
    assert len(hashes) >= 2 and len(set(hashes)) == len(hashes)


def test_the_environment_holds_exactly_the_locked_versions() -> None:
    locked: dict[str, set[str]] = {}
    for package in LOCK["package"]:
        locked.setdefault(canonicalize_name(package["name"]), set()).add(package["version"])
    installed = {canonicalize_name(d.metadata["Name"]): d.version for d in importlib.metadata.distributions()}
    assert PROJECT in installed, "the project itself is not installed in this environment"
    # pip and setuptools come with a plain venv; uv's exact sync removes them, a pip-made venv keeps them
    wrong = {
        name: version
        for name, version in installed.items()
        if name not in {"pip", "setuptools"} and version not in locked.get(name, set())
    }
    assert not wrong, f"installed but not in uv.lock at that version: {wrong}; install with ./dev"


UV = REPO / os.environ.get("ARAMIS_TOOLS", ".tools") / "bin" / "uv"


@pytest.mark.skipif(not UV.exists(), reason="uv is installed by ./dev into .tools (run the suite with ./dev test)")
def test_uv_finds_the_lock_current(tmp_path: Path) -> None:
    out = subprocess.run(
        [str(UV), "lock", "--check", "--offline"],
        cwd=REPO,
        capture_output=True,
        text=True,
        env={"PATH": "/usr/bin:/bin", "HOME": str(tmp_path), "UV_PYTHON": sys.executable},
    )
    assert out.returncode == 0, out.stderr
