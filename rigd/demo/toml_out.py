"""Write a config dict as TOML (tables, arrays of tables, scalars, lists of scalars; None left out).

Just enough for the configs the fake trolley writes; ``tomllib`` reads them back (checked in
tests/test_fake_trolley.py), so no TOML-writing dependency is needed.
"""

from __future__ import annotations

import json
from typing import Any


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} as a TOML value")


def _is_table(v: Any) -> bool:
    return isinstance(v, dict)


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def dumps(data: dict[str, Any], _prefix: str = "") -> str:
    lines: list[str] = []
    for k, v in data.items():
        if v is None or _is_table(v) or _is_table_array(v):
            continue
        lines.append(f"{k} = {_value(v)}")
    for k, v in data.items():
        name = f"{_prefix}{k}"
        if _is_table(v):
            lines += ["", f"[{name}]", dumps(v, name + ".").strip("\n")]
        elif _is_table_array(v):
            for item in v:
                lines += ["", f"[[{name}]]", dumps(item, name + ".").strip("\n")]
    return "\n".join(x for x in lines if x is not None) + "\n"
