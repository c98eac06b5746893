"""Load the named SQL files that live under ``sql/``.

From a checkout (or an editable install) they are read from the top-level
``sql/`` folder; an installed wheel carries the same files as the package data
``pipeline/sql``.  Each file starts with a comment header saying what it
produces.
"""
from __future__ import annotations

from functools import lru_cache
from importlib import resources
from pathlib import Path

_CHECKOUT_SQL = Path(__file__).resolve().parents[2] / "sql"


def sql_root() -> Path:
    """The folder holding the SQL files: the installed package data, else the checkout's.

    The package data is looked at first: next to an installed ``pipeline`` the
    parent folder is ``site-packages``, whose ``sql`` (if any) belongs to some
    other distribution.
    """
    packaged = Path(str(resources.files("pipeline") / "sql"))
    if (packaged / "store" / "schema").is_dir():
        return packaged
    if (_CHECKOUT_SQL / "store" / "schema").is_dir():
        return _CHECKOUT_SQL
    raise FileNotFoundError(f"radalign's SQL files are missing: neither {packaged} nor {_CHECKOUT_SQL} "
                            f"has a schema/ folder")


@lru_cache(maxsize=None)
def load(name: str) -> str:
    """Text of ``sql/<name>.sql``; ``name`` may contain a sub-folder ("estimate/align/groups")."""
    path = sql_root() / f"{name}.sql"
    if not path.is_file():
        raise FileNotFoundError(f"SQL file not found: {path}")
    return path.read_text(encoding="utf-8")


def migrations() -> list[tuple[int, str]]:
    """(version, SQL) for every ``sql/store/schema/NNN_*.sql``, in version order."""
    out = []
    for path in sorted((sql_root() / "store" / "schema").glob("[0-9][0-9][0-9]_*.sql")):
        out.append((int(path.name[:3]), path.read_text(encoding="utf-8")))
    return out
