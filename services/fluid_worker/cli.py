"""``aramis fluid generalize``: generalize a demonstrated 2-D primitive from a CSV file (thesis 5.7.4 item 1).

::

    aramis fluid generalize --demo FILE.csv --start X,Y [--obstacle circle:X,Y,R ...]
                            [--obstacle polygon:X1,Y1;X2,Y2;... ...] [--grid N] [--rate HZ]
                            [--bus [--timeout S]]

The CSV has the header ``t,x,y`` (seconds, and metres or any other length
unit used consistently by ``--start`` and ``--obstacle``), one sample per
line, time stamps increasing. The generated path is printed on stdout as one
JSON object ``{"t": [...], "xy": [[x, y], ...], "warnings": [...]}``; each
warning is also printed on stderr. The computation is the worker's own
(:func:`services.fluid_worker.handlers.solve`), run in this process, or with
``--bus`` sent to the fluid workers of the running system: the bus at
``ARAMIS_NATS_URL``, or else the one the system started from the data
directory (``ARAMIS_DATA_DIR``) wrote into its ``system.json``. Values that
begin with a minus are read as typed (``--start -0.02,0.01``).

Exit codes: 0 on success, 2 for bad input (a file that cannot be read, a
missing header, a value that is not a finite number, fewer than three
samples, time stamps that do not increase: the message on stderr names the
line and the column), 1 when the bus does not answer or no system runs.
"""

from __future__ import annotations

import argparse
import asyncio
import csv
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from shared.errors import AramisError, InvalidInput
from shared.schemas.fluid import (
    CircleObstacle,
    GeneralizeRequest,
    Obstacle,
    PolygonObstacle,
    error_from_validation,
)

COLUMNS = ("t", "x", "y")
MIN_ROWS = 3


def read_demo_csv(path: Path) -> tuple[list[float], list[tuple[float, float]]]:
    """``(t, xy)`` of a ``t,x,y`` CSV file; :class:`InvalidInput` (``field="demo"``) naming the line and column.

    The header names the columns (any order, surrounding spaces ignored);
    blank lines are skipped. Time stamps must increase strictly.
    """
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise InvalidInput(f"{path}: cannot read the demonstration: {exc}", field="demo", path=str(path)) from exc
    rows = [(number, row) for number, row in enumerate(csv.reader(text.splitlines()), start=1) if row]
    if not rows:
        raise InvalidInput(f"{path}: the file is empty; expected the header t,x,y", field="demo", path=str(path))
    header_line, header = rows[0]
    names = [h.strip().lower() for h in header]
    if sorted(names) != sorted(COLUMNS):
        raise InvalidInput(
            f"{path} line {header_line}: expected the header t,x,y, got {','.join(header)!r}",
            field="demo",
            path=str(path),
            line=header_line,
        )
    index = {name: names.index(name) for name in COLUMNS}
    t: list[float] = []
    xy: list[tuple[float, float]] = []
    for number, row in rows[1:]:
        if len(row) != len(COLUMNS):
            raise InvalidInput(
                f"{path} line {number}: expected 3 values (t,x,y), got {len(row)}",
                field="demo",
                path=str(path),
                line=number,
            )
        values: dict[str, float] = {}
        for name in COLUMNS:
            cell = row[index[name]].strip()
            try:
                value = float(cell)
            except ValueError:
                raise InvalidInput(
                    f"{path} line {number}, column {name}: {cell!r} is not a number",
                    field="demo",
                    path=str(path),
                    line=number,
                    column=name,
                ) from None
            if not math.isfinite(value):
                raise InvalidInput(
                    f"{path} line {number}, column {name}: {cell!r} is not a finite number",
                    field="demo",
                    path=str(path),
                    line=number,
                    column=name,
                )
            values[name] = value
        if t and values["t"] <= t[-1]:
            raise InvalidInput(
                f"{path} line {number}, column t: {values['t']:g} does not come after the previous time stamp "
                f"{t[-1]:g}",
                field="demo",
                path=str(path),
                line=number,
                column="t",
            )
        t.append(values["t"])
        xy.append((values["x"], values["y"]))
    if len(t) < MIN_ROWS:
        raise InvalidInput(
            f"{path}: {len(t)} sample(s), at least {MIN_ROWS} needed", field="demo", path=str(path), rows=len(t)
        )
    return t, xy


def parse_point(text: str, *, field: str) -> tuple[float, float]:
    """``"X,Y"`` as two finite floats; :class:`InvalidInput` naming ``field`` otherwise."""
    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        x, y = float(parts[0]), float(parts[1])
    except ValueError:
        raise InvalidInput(f"Expected {field} as X,Y, got {text!r}", field=field) from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise InvalidInput(f"Expected {field} as finite X,Y, got {text!r}", field=field)
    return x, y


def parse_obstacle(text: str) -> Obstacle:
    """``circle:X,Y,R`` or ``polygon:X1,Y1;X2,Y2;...`` through the core's parser, as a request obstacle."""
    from services.fluid_worker.core.generalize import Circle, obstacle_from_spec

    shape = obstacle_from_spec(text)
    if isinstance(shape, Circle):
        return CircleObstacle(x=shape.x, y=shape.y, r=shape.r)
    return PolygonObstacle(vertices=[(float(x), float(y)) for x, y in shape.vertices])


def build_request(args: argparse.Namespace) -> GeneralizeRequest:
    """The request the arguments describe (the same one the worker would get)."""
    from pydantic import ValidationError

    t, xy = read_demo_csv(args.demo)
    start = parse_point(args.start, field="start")
    try:
        return GeneralizeRequest(
            t=t,
            xy=xy,
            start=start,
            obstacles=[parse_obstacle(o) for o in args.obstacle],
            grid=args.grid,
            rate=args.rate,
        )
    except ValidationError as exc:
        body = error_from_validation(exc, what="arguments")
        raise InvalidInput(body.message, field=body.field) from None


async def _over_bus(request: GeneralizeRequest, timeout: float) -> dict[str, Any]:
    from shared.bus import open_bus
    from shared.config import ServiceSettings
    from shared.errors import ConfigError, StateConflict
    from shared.fluid_client import request_generalize
    from shared.running import read_running

    settings = ServiceSettings()
    if not settings.nats_url:
        try:
            system = read_running(settings.data_dir)
        except ConfigError as exc:
            # Not bad input: the system is not running (exit 1, as when its bus does not answer).
            raise StateConflict(f"--bus: {exc.message}; or set ARAMIS_NATS_URL", field="nats_url") from None
        settings = settings.model_copy(update={"nats_url": system.nats})
    async with open_bus(settings, name="aramis-fluid-cli") as bus:
        result = await request_generalize(bus, request, timeout=timeout)
    return result.to_json()


def _generalize(args: argparse.Namespace) -> int:
    request = build_request(args)
    if args.bus:
        out = asyncio.run(_over_bus(request, args.timeout))
    else:
        from services.fluid_worker.handlers import solve

        out = solve(request).to_json()
    for warning in out["warnings"]:
        print(f"warning: {warning}", file=sys.stderr)
    json.dump(out, sys.stdout, allow_nan=False)
    sys.stdout.write("\n")
    return 0


def cmd_generalize(args: argparse.Namespace) -> int:
    """``aramis fluid generalize``: bad input is a message on stderr and exit code 2, a bus that fails 1."""
    try:
        return _generalize(args)
    except InvalidInput as exc:
        print(f"error: {exc.message}", file=sys.stderr)
        return 2
    except AramisError as exc:
        print(f"error: {exc.message}", file=sys.stderr)
        return 1


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Add ``fluid`` (with ``generalize``) to the subcommands ``sub`` of the ``aramis`` parser."""
    p_fluid: argparse.ArgumentParser = sub.add_parser("fluid", help="2-D primitives generalized by a fluid simulation")
    fluid_sub = p_fluid.add_subparsers(dest="fluid_command", required=True)
    p_gen = fluid_sub.add_parser(
        "generalize",
        help="generate a demonstrated 2-D path from a new start, around obstacles; prints JSON",
        description=__doc__.splitlines()[0] if __doc__ else None,
    )
    p_gen.add_argument("--demo", type=Path, required=True, help="CSV file with the header t,x,y")
    p_gen.add_argument("--start", required=True, help="start point X,Y (the CSV's length unit)")
    p_gen.add_argument(
        "--obstacle",
        action="append",
        default=[],
        help="circle:X,Y,R or polygon:X1,Y1;X2,Y2;...; repeat for more",
    )
    p_gen.add_argument("--grid", type=int, default=50, help="cells along the longer side (default 50)")
    p_gen.add_argument("--rate", type=float, default=None, help="output samples per second (default: the core's)")
    p_gen.add_argument(
        "--bus", action="store_true", help="send it to the running system's fluid workers (or at ARAMIS_NATS_URL)"
    )
    p_gen.add_argument("--timeout", type=float, default=60.0, help="s to wait for a worker with --bus (default 60)")
    p_gen.set_defaults(func=cmd_generalize)
    return p_fluid


def main(argv: Sequence[str] | None = None) -> int:
    """``aramis fluid ...`` on its own: ``main(["generalize", "--demo", "d.csv", "--start", "0,0"])``."""
    from services.argv import join_negative_values, value_options

    parser = argparse.ArgumentParser(prog="aramis")
    add_parser(parser.add_subparsers(dest="command", required=True))
    argv = ["fluid", *(argv if argv is not None else sys.argv[1:])]
    args = parser.parse_args(join_negative_values(argv, value_options(parser)))
    code: int = args.func(args)
    return code


if __name__ == "__main__":
    sys.exit(main())
