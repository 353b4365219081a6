"""``aramis fluid generalize``: a CSV demonstration in, the generated path as JSON out; bad files exit 2."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from services.fluid_worker import cli
from services.fluid_worker.handlers import solve
from shared.schemas.fluid import CircleObstacle, GeneralizeRequest
from tests.system import REPO


def quarter_circle(n: int = 25) -> tuple[list[float], list[tuple[float, float]]]:
    t = [i / (n - 1) for i in range(n)]
    return t, [(0.05 * math.cos(0.5 * math.pi * s), 0.05 * math.sin(0.5 * math.pi * s)) for s in t]


def write_csv(path: Path, t: list[float], xy: list[tuple[float, float]], header: str = "t,x,y") -> Path:
    lines = [header] + [f"{ti!r},{x!r},{y!r}" for ti, (x, y) in zip(t, xy, strict=True)]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_prints_the_generated_path_as_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    t, xy = quarter_circle()
    demo = write_csv(tmp_path / "demo.csv", t, xy)
    code = cli.main(
        ["generalize", "--demo", str(demo), "--start", "0.045,0.002", "--obstacle", "circle:0.04,0.03,0.004"]
    )
    out = capsys.readouterr()
    assert code == 0, out.err
    printed = json.loads(out.out)
    assert set(printed) == {"t", "xy", "warnings"}
    assert len(printed["t"]) == len(printed["xy"]) >= 2
    assert all(len(p) == 2 for p in printed["xy"])
    # The same request through the worker's function, computed here: the CLI prints exactly that.
    local = solve(
        GeneralizeRequest(t=t, xy=xy, start=(0.045, 0.002), obstacles=[CircleObstacle(x=0.04, y=0.03, r=0.004)])
    )
    assert np.allclose(printed["xy"], local.xy, rtol=0, atol=1e-12)
    assert printed["warnings"] == list(local.warnings)
    for warning in printed["warnings"]:
        assert warning in out.err


def test_reads_columns_in_any_order_and_skips_blank_lines(tmp_path: Path) -> None:
    path = tmp_path / "demo.csv"
    path.write_text(" y , t , x \n\n2.0,0.0,1.0\n3.0,0.5,1.5\n\n4.0,1.0,2.0\n")
    t, xy = cli.read_demo_csv(path)
    assert t == [0.0, 0.5, 1.0]
    assert xy == [(1.0, 2.0), (1.5, 3.0), (2.0, 4.0)]


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("", "empty"),
        ("0,0,0\n0.5,1,0\n1,2,0\n", "line 1: expected the header t,x,y"),
        ("t,x\n0,0\n0.5,1\n1,2\n", "line 1: expected the header t,x,y"),
        ("t,x,y\n0,0,0\n0.5,one,0\n1,2,0\n", "line 3, column x: 'one' is not a number"),
        ("t,x,y\n0,0,0\n0.5,1,nan\n1,2,0\n", "line 3, column y: 'nan' is not a finite number"),
        ("t,x,y\n0,0,0\n0.5,1\n1,2,0\n", "line 3: expected 3 values"),
        ("t,x,y\n0,0,0\n1,1,0\n", "2 sample(s), at least 3 needed"),
        ("t,x,y\n0,0,0\n1,1,0\n1,2,0\n", "line 4, column t"),
    ],
)
def test_a_bad_file_exits_2_with_the_reason(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, reason: str
) -> None:
    demo = tmp_path / "demo.csv"
    demo.write_text(text)
    code = cli.main(["generalize", "--demo", str(demo), "--start", "0,0"])
    out = capsys.readouterr()
    assert code == 2
    assert out.out == ""
    assert reason in out.err and str(demo) in out.err


@pytest.mark.parametrize(
    ("args", "reason"),
    [
        (["--start", "0.04"], "start"),
        (["--start", "0.04,0", "--obstacle", "square:1,2"], "obstacle"),
        (["--start", "0.04,0", "--grid", "10"], "grid"),
        (["--start", "0.04,0", "--rate", "-5"], "rate"),
    ],
)
def test_bad_arguments_exit_2_naming_them(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], reason: str
) -> None:
    demo = write_csv(tmp_path / "demo.csv", *quarter_circle())
    code = cli.main(["generalize", "--demo", str(demo), *args])
    out = capsys.readouterr()
    assert code == 2 and out.out == ""
    assert reason in out.err


def test_a_missing_file_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = cli.main(["generalize", "--demo", str(tmp_path / "nowhere.csv"), "--start", "0,0"])
    assert code == 2
    assert "nowhere.csv" in capsys.readouterr().err


def test_runs_as_a_module(tmp_path: Path) -> None:
    demo = tmp_path / "demo.csv"
    demo.write_text("t,x,y\n0,0,0\n")
    out = subprocess.run(
        [sys.executable, "-m", "services.fluid_worker.cli", "generalize", "--demo", str(demo), "--start", "0,0"],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert out.returncode == 2 and "at least 3 needed" in out.stderr


@pytest.mark.parametrize("entry", ["fluid", "aramis"])
def test_coordinates_that_begin_with_a_minus_are_read_as_typed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], entry: str
) -> None:
    demo = write_csv(tmp_path / "demo.csv", *quarter_circle())
    args = ["generalize", "--demo", str(demo), "--start", "-0.002,0.004", "--obstacle", "circle:-0.01,-0.01,0.002"]
    if entry == "fluid":
        code = cli.main(args)
    else:
        from services.cli import main as aramis_main

        code = aramis_main(["fluid", *args])
    out = capsys.readouterr()
    assert code == 0, out.err
    start = json.loads(out.out)["xy"][0]
    assert start == pytest.approx([-0.002, 0.004], abs=1e-12)


def test_bus_without_a_running_system_says_how_to_get_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("ARAMIS_DATA_DIR", str(tmp_path))
    demo = write_csv(tmp_path / "demo.csv", *quarter_circle())
    code = cli.main(["generalize", "--demo", str(demo), "--start", "0.045,0.002", "--bus"])
    err = capsys.readouterr().err
    assert code == 1
    assert "no running system" in err and "ARAMIS_NATS_URL" in err
