"""Rows of one integer table found in another: the membrane triangles among the cells' faces (meshes.anchors), an
anchor's cell corners among one rank's cells (field_fem.side_evaluation). Plain numpy: any package may use it."""
import numpy as np


def match_rows(queries, table):
    """Indices of the query rows that occur in table (m,), and the table row of each (m,); rows compare as wholes
    (sort them first to compare as sets)."""
    keys, inverse = np.unique(np.vstack([table, queries]), axis=0, return_inverse=True)
    row_of_key = np.full(len(keys), -1)
    row_of_key[inverse[:len(table)]] = np.arange(len(table))
    rows = row_of_key[inverse[len(table):]]
    hit = np.flatnonzero(rows >= 0)
    return hit, rows[hit]
