"""The bench's CAN database, ``bench.dbc`` next to this file, loaded with cantools."""

from __future__ import annotations

from pathlib import Path

import cantools

DBC_PATH = Path(__file__).resolve().with_name("bench.dbc")


def load_database(path: Path | str = DBC_PATH) -> cantools.database.can.Database:
    """The bench DBC as a cantools Database (strict: overlapping or oversized signals refused)."""
    return cantools.database.load_file(str(path), database_format="dbc", strict=True)
