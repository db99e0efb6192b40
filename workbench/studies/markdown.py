"""Tables of the studies' ``summary.md`` as Markdown (pipe tables), without tabulate.

>>> import pandas as pd
>>> print(markdown_table(pd.DataFrame({"controller": ["nmpc"], "rate": [0.25]})))
| controller | rate |
|---|---|
| nmpc | 0.25 |
"""

from __future__ import annotations

import math

__all__ = ["markdown_table"]


def _cell(value, digits: int) -> str:
    if isinstance(value, float):
        return "" if math.isnan(value) else f"{value:.{digits}g}"
    # a pipe inside a cell would end it
    return str(value).replace("|", "\\|").replace("\n", " ")


def markdown_table(df, *, index: bool = False, digits: int = 4) -> str:
    """A ``pandas.DataFrame`` as a Markdown pipe table (header, rule, one line a row).

    Parameters
    ----------
    df : pandas.DataFrame
    index : bool
        Include the index as the first column (named by ``df.index.name``).
    digits : int
        Significant digits of floats; NaN is an empty cell.
    """
    if index:
        df = df.reset_index()
    head = "| " + " | ".join(_cell(c, digits) for c in df.columns) + " |"
    rule = "|" + "---|" * len(df.columns)
    body = [
        "| " + " | ".join(_cell(v, digits) for v in row) + " |"
        for row in df.itertuples(index=False)
    ]
    return "\n".join([head, rule, *body])
