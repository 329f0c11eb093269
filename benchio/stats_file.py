"""A node's figures at exit: one JSON object, to a file (``--stats PATH``) or to stdout."""

from __future__ import annotations

import json


def write_stats(record: dict, path: str | None) -> None:
    """``record`` as one line of JSON (no NaN: a figure that cannot be given is left out)."""
    text = json.dumps(record, allow_nan=False)
    if path:
        with open(path, "w") as handle:
            handle.write(text + "\n")
    else:
        print(text)
