"""ACS PUMS household incomes by race, for the SNAP experiment (paper appendix "SNAP Allocation").

The paper uses the 1-year ACS PUMS person records of Washington DC with RAC1P = 1 (White
alone) or 2 (Black or African American alone), household income HINCP (missing incomes
dropped): 5,304 records, 2,933 White and 2,371 Black.

Two sources of incomes, chosen by ``env.data_path``:

- a CSV file (``load_acs_csv``): either one table with columns RAC1P and HINCP (e.g.
  ``/work/shared/data/acs_dc_race_income.csv``), or the census bureau's person file
  ``psam_p11.csv`` (RAC1P, SERIALNO) whose household file ``psam_h11.csv`` (SERIALNO, HINCP)
  lies beside it; HINCP is taken as recorded (no ADJINC inflation adjustment).
- ``data_path: null`` (the default, and all that a clean clone has): the summary committed
  as package data, ``acs_dc_income_summary.json``: the group sizes and 201 quantiles
  (levels 0, 1/200, ..., 1) of income per group, computed from the shared file by
  ``summarize``. The SNAP env (:mod:`mipriv.envs.snap`) samples from the piecewise-linear
  inverse CDF through those quantiles, an approximation of the empirical distribution
  that is exact at the 201 levels (the tests compare it with the records where the file
  is present). The microdata file itself is not part of the repository.

Regenerate the committed summary from the shared file with::

    .venv/bin/python -m mipriv.data.acs /work/shared/data/acs_dc_race_income.csv
"""

from __future__ import annotations

import json
import re
import sys
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from mipriv.errors import UserError

GROUPS = {1: "White", 2: "Black"}  # RAC1P code -> name; u = index in this order (0 White, 1 Black)
SUMMARY_FILE = "acs_dc_income_summary.json"
N_QUANTILES = 200


@dataclass(frozen=True)
class GroupIncomes:
    """Household incomes (dollars) of each group, in the order of ``GROUPS``.

    Either the records themselves (``incomes``) or a quantile summary (``levels`` float [K],
    ``quantiles`` float [G, K]); ``counts`` are the records per group either way.
    """

    counts: tuple
    source: str
    incomes: tuple | None = None  # G arrays of dollars
    levels: np.ndarray | None = None
    quantiles: np.ndarray | None = None

    @property
    def total(self) -> int:
        return int(sum(self.counts))

    def group_probs(self) -> np.ndarray:
        c = np.asarray(self.counts, float)
        return c / c.sum()

    def quantile_table(self, n: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(levels float [n+1], quantiles float [G, n+1]) in dollars; a summary gives its own table."""
        if self.quantiles is not None:
            return self.levels, self.quantiles
        n = N_QUANTILES if n is None else int(n)
        levels = np.linspace(0.0, 1.0, n + 1)
        return levels, np.stack([np.quantile(x, levels) for x in self.incomes])


def _read_csv(path: Path, columns=None, nrows=None):
    import pandas as pd

    try:
        return pd.read_csv(path, usecols=columns, nrows=nrows)
    except ValueError as e:  # usecols names a column the file lacks
        raise UserError(f"{path}: {str(e).splitlines()[0]}") from None
    except Exception as e:
        raise UserError(f"cannot read {path} as CSV: {str(e).splitlines()[0] if str(e) else type(e).__name__}") from None


def load_acs_csv(path) -> GroupIncomes:
    """Incomes by group from an ACS PUMS-format CSV (see the module docstring for layouts).

    Keeps records with RAC1P in ``GROUPS`` and a non-missing HINCP.
    """
    path = Path(path)
    if not path.is_file():
        raise UserError(f"env.data_path: no such file {path}")
    import pandas as pd

    header = list(_read_csv(path, nrows=0).columns) if path.stat().st_size else []
    if "RAC1P" not in header:
        raise UserError(f"{path} has no RAC1P column (columns: {', '.join(map(str, header[:8])) or 'none'})")
    if "HINCP" in header:
        table = _read_csv(path, ["RAC1P", "HINCP"])
    elif "SERIALNO" in header:  # person file: household income from the household file beside it
        house = path.with_name(path.name.replace("psam_p", "psam_h"))
        if house == path or not house.is_file():
            raise UserError(f"{path} has no HINCP column, and no household file {house} to join on SERIALNO")
        persons = _read_csv(path, ["SERIALNO", "RAC1P"])
        households = _read_csv(house, ["SERIALNO", "HINCP"])
        table = persons.merge(households, on="SERIALNO", how="left")
    else:
        raise UserError(f"{path} has neither an HINCP column nor SERIALNO to find it in a household file")
    rac = pd.to_numeric(table["RAC1P"], errors="coerce")
    income = pd.to_numeric(table["HINCP"], errors="coerce")
    incomes = tuple(income[(rac == code) & income.notna()].to_numpy(float) for code in GROUPS)
    if any(len(x) == 0 for x in incomes):
        raise UserError(f"{path}: no records with an income for RAC1P {[c for c, x in zip(GROUPS, incomes) if len(x) == 0]}")
    return GroupIncomes(counts=tuple(len(x) for x in incomes), source=str(path), incomes=incomes)


def summarize(data: GroupIncomes, n: int = N_QUANTILES) -> dict:
    """The committed summary: group sizes and n+1 income quantiles per group (dollars)."""
    levels, quantiles = data.quantile_table(n)
    return {
        "description": "ACS 1-year PUMS, Washington DC, household income HINCP (dollars) of person records "
                       "with RAC1P 1 (White alone) / 2 (Black alone); missing incomes dropped. Quantiles at "
                       "levels k/n, k = 0..n (linear interpolation, numpy default).",
        "source": Path(data.source).name,
        "groups": {name: {"rac1p": code, "count": int(c), "quantiles": [round(float(v), 2) for v in q]}
                   for (code, name), c, q in zip(GROUPS.items(), data.counts, quantiles)},
        "levels": [round(float(v), 6) for v in levels],
    }


def load_summary(path=None) -> GroupIncomes:
    """The committed quantile summary (package data), or a summary JSON at ``path``."""
    if path is None:
        text = resources.files("mipriv.data").joinpath(SUMMARY_FILE).read_text()
        source = f"mipriv/data/{SUMMARY_FILE}"
    else:
        text, source = Path(path).read_text(), str(path)
    try:
        s = json.loads(text)
        groups = [s["groups"][name] for name in GROUPS.values()]
        levels = np.asarray(s["levels"], float)
        quantiles = np.asarray([g["quantiles"] for g in groups], float)
        counts = tuple(int(g["count"]) for g in groups)
    except (ValueError, KeyError, TypeError) as e:
        raise UserError(f"{source} is not an income summary (see mipriv/data/acs.py): {type(e).__name__}: {e}") from None
    if quantiles.shape != (len(GROUPS), len(levels)) or levels[0] != 0.0 or levels[-1] != 1.0:
        raise UserError(f"{source}: need one quantile per level for each group, levels from 0 to 1")
    return GroupIncomes(counts=counts, source=source, levels=levels, quantiles=quantiles)


def load_incomes(data_path) -> GroupIncomes:
    """``env.data_path``: None = the committed summary; a .json = a summary; else a PUMS CSV."""
    if data_path is None:
        return load_summary()
    if str(data_path).endswith(".json"):
        if not Path(data_path).is_file():
            raise UserError(f"env.data_path: no such file {data_path}")
        return load_summary(data_path)
    return load_acs_csv(data_path)


def _dump(summary: dict) -> str:
    """JSON with each number list on one line (a short, diffable file)."""
    text = json.dumps(summary, indent=1)
    return re.sub(r"\[\s+([-0-9.,\s]+?)\s+\]", lambda m: "[" + re.sub(r"\s+", " ", m.group(1)) + "]", text) + "\n"


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m mipriv.data.acs PATH_TO_ACS_CSV  (writes mipriv/data/" + SUMMARY_FILE + ")", file=sys.stderr)
        return 2
    data = load_acs_csv(argv[0])
    out = Path(__file__).with_name(SUMMARY_FILE)
    out.write_text(_dump(summarize(data)))
    print(f"{out}: {data.total} records, " + ", ".join(f"{n} {c}" for n, c in zip(GROUPS.values(), data.counts)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
