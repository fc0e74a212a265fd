"""A sweep's table of runs: NAME.csv and NAME.json in its folder, rewritten (atomically) as each run completes."""
from __future__ import annotations

from pathlib import Path
from typing import Callable

from coupling.outputs import write_table


class RunTable:
    """The rows of a sweep's runs, kept in `order` (default: as added); NAME.json holds `head`, the rows under
    `rows_key` and, once written with one, a closing entry under `tail_key` (a summary, the totals)."""

    def __init__(self, folder: Path, name: str, columns, head: dict, rows_key: str, tail_key: str,
                 rows=(), order: Callable[[dict], object] | None = None):
        self.folder, self.name, self.columns, self.head = folder, name, columns, head
        self.rows_key, self.tail_key, self.order, self.rows = rows_key, tail_key, order, list(rows)

    def add(self, row: dict) -> None:
        self.rows.append(row)
        if self.order is not None:
            self.rows.sort(key=self.order)
        self.write()

    def write(self, tail: dict | None = None) -> None:
        write_table(self.folder, self.name, {**self.head, self.rows_key: self.rows, self.tail_key: tail}, self.rows,
                    self.columns)
