"""Bounded integers and numbers that are numbers: the types of every integer and float a service takes as input.

Two kinds of input, two kinds of type:

* **Path and query parameters** arrive as text, so FastAPI parses them
  leniently (``?offset=7`` is 7). Their types here only bound the value:
  :data:`Int64`, :data:`Int32`, :data:`Id`, :data:`Offset`. Python's ``int``
  has no upper bound, but the store's drivers do: SQLite raises
  ``OverflowError`` beyond 64 bits, and PostgreSQL refuses a value beyond 32
  bits for an ``INTEGER`` column, both a 500 where a 422 naming the parameter
  belongs.
* **JSON bodies** (and the bus messages of the same models) carry typed
  values, and there a number must be a JSON number. Pydantic's lax mode takes
  ``true`` as 1 and ``"1.5"`` as 1.5 for an int or float field; the
  ``Json*`` types are strict, so a bool or a string is a 422 naming the field.
  Strict float still takes an integer (JSON ``1`` for a float field), and in
  Python NumPy's float and integer scalars, so models built internally from
  NumPy values keep working. Strict int takes only an ``int``: not ``1.0``,
  not a NumPy integer (convert with ``int()`` first).

Strictness is pydantic-core's own (``Strict()``, in Rust): a model built
every control cycle pays nothing for it (``Pose`` and the joint sample the
gateway publishes build as fast as with lax floats), where a Python validator
per element would cost about 40 % more on a 3-vector.

The bounds are ``annotated_types`` constraints of the type itself, so they
hold wherever it is used (a bare path parameter, a query parameter with a
``Query()`` of its own, a model field beside a ``Field()``) and show in the
OpenAPI document as ``minimum`` and ``maximum``. FastAPI's OpenAPI models keep the bounds
of a schema nested in ``anyOf`` (a nullable body field) as floats, which
cannot hold 2**63 - 1 (it reads 2**63): a nullable body integer that is
documented exactly is one of 32 bits or a narrower ``Field(ge=..., le=...)``.
"""

from __future__ import annotations

from typing import Annotated

from annotated_types import Interval
from pydantic import AllowInfNan, Strict

INT64_MIN = -(2**63)
INT64_MAX = 2**63 - 1
INT32_MIN = -(2**31)
INT32_MAX = 2**31 - 1

#: The largest id the store hands out: its id columns are ``INTEGER``, 32 bits on PostgreSQL (a larger
#: value there is a driver error, not "not found"); SQLite counts its ids up from 1 and never gets near.
ID_MAX = INT32_MAX

# --- path and query parameters: bounds only ---------------------------------------------------------------------

#: Any integer that fits 64 bits.
Int64 = Annotated[int, Interval(ge=INT64_MIN, le=INT64_MAX)]
#: Any integer that fits 32 bits: what an ``INTEGER`` column of the store holds on every engine.
Int32 = Annotated[int, Interval(ge=INT32_MIN, le=INT32_MAX)]
#: The id of a row of the store (ids start at 1).
Id = Annotated[int, Interval(ge=1, le=ID_MAX)]
#: How many rows of a listing to skip.
Offset = Annotated[int, Interval(ge=0, le=INT64_MAX)]

# --- JSON bodies: strict and bounded ----------------------------------------------------------------------------

#: An integer of a JSON body that fits 64 bits; never a bool, a string or a float.
JsonInt64 = Annotated[int, Strict(), Interval(ge=INT64_MIN, le=INT64_MAX)]
#: An integer of a JSON body that fits an ``INTEGER`` column of the store.
JsonInt32 = Annotated[int, Strict(), Interval(ge=INT32_MIN, le=INT32_MAX)]
#: The id of a row of the store in a JSON body.
JsonId = Annotated[int, Strict(), Interval(ge=1, le=ID_MAX)]
#: A number of a JSON body: an integer or a float, never a bool or a string.
JsonFloat = Annotated[float, Strict()]
#: A finite number of a JSON body (JSON has no NaN, but Python's parser reads ``NaN`` and ``Infinity``).
JsonFiniteFloat = Annotated[float, Strict(), AllowInfNan(False)]

__all__ = [
    "ID_MAX",
    "INT32_MAX",
    "INT32_MIN",
    "INT64_MAX",
    "INT64_MIN",
    "Id",
    "Int32",
    "Int64",
    "JsonFiniteFloat",
    "JsonFloat",
    "JsonId",
    "JsonInt32",
    "JsonInt64",
    "Offset",
]
