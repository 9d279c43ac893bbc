"""Tables of mean and std at chosen times: one method, or several side by side (the reference's Table 4-1)."""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import xarray as xr

from fmuq.report.figures import METHOD_LABELS


@dataclass
class Table:
    """A small table with a Markdown and a CSV rendering."""
    columns: list[str]
    rows: list[list] = field(default_factory=list)

    def markdown(self, digits: int = 4) -> str:
        def cell(v) -> str:
            if isinstance(v, float):
                return "" if np.isnan(v) else f"{v:.{digits}f}"
            return str(v)
        lines = ["| " + " | ".join(self.columns) + " |", "|" + "---|" * len(self.columns)]
        lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in self.rows]
        return "\n".join(lines) + "\n"

    def write_csv(self, path: Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(self.columns)
            writer.writerows([["" if isinstance(v, float) and np.isnan(v) else v for v in row] for row in self.rows])
        return path


def _labels(stats_list: Sequence[xr.Dataset], labels: Sequence[str] | None) -> list[str]:
    if labels is not None:
        return list(labels)
    names = [METHOD_LABELS.get(str(s.attrs.get("method", "")), str(s.attrs.get("method", "?"))) for s in stats_list]
    return [n if names.count(n) == 1 else f"{n} ({k + 1})" for k, n in enumerate(names)]


def _at(stats: xr.Dataset, var: str, output: str, time: float) -> float:
    da = stats[var].sel(output=output)
    i = int(np.abs(stats["time"].values - time).argmin())
    return float(da.values[i])


def compare_methods(stats_list: Sequence[xr.Dataset], times: Sequence[float], outputs: Sequence[str] | None = None,
                    labels: Sequence[str] | None = None, ci: bool = False) -> Table:
    """Mean and std of each output at each time, one column pair per statistics dataset (nearest stored time).

    Outputs default to those present in every dataset. With ci=True the Monte Carlo 95 % bounds are added.
    """
    labels = _labels(stats_list, labels)
    if outputs is None:
        common = [str(o) for o in stats_list[0]["output"].values]
        outputs = [o for o in common if all(o in s["output"].values for s in stats_list)]
    columns = ["output", "time [s]"]
    for label in labels:
        columns += [f"{label} mean", f"{label} std"]
        if ci:
            columns += [f"{label} mean 95% CI", f"{label} std 95% CI"]
    table = Table(columns)
    for output in outputs:
        for time in times:
            row: list = [output, float(time)]
            for s in stats_list:
                row += [_at(s, "mean", output, time), _at(s, "std", output, time)]
                if ci:
                    lo, hi = _at(s, "mean_ci_low", output, time), _at(s, "mean_ci_high", output, time)
                    slo, shi = _at(s, "std_ci_low", output, time), _at(s, "std_ci_high", output, time)
                    row += ["" if np.isnan(lo) else f"[{lo:.4f}, {hi:.4f}]",
                            "" if np.isnan(slo) else f"[{slo:.4f}, {shi:.4f}]"]
            table.rows.append(row)
    return table


def moments_table(stats: xr.Dataset, times: Sequence[float]) -> Table:
    """One method: mean, std, the 95 % confidence bounds and the 2.5/97.5 % quantiles at chosen times."""
    columns = ["output", "time [s]", "mean", "std", "mean CI low", "mean CI high", "std CI low", "std CI high",
               "q 2.5 %", "q 97.5 %"]
    table = Table(columns)
    q = stats["quantile"].values
    for output in [str(o) for o in stats["output"].values]:
        for time in times:
            i = int(np.abs(stats["time"].values - time).argmin())
            row = [output, float(stats["time"].values[i])]
            row += [_at(stats, v, output, time) for v in ("mean", "std", "mean_ci_low", "mean_ci_high",
                                                           "std_ci_low", "std_ci_high")]
            quant = stats["quantiles"].sel(output=output).values[:, i]
            for target in (0.025, 0.975):
                k = np.flatnonzero(np.isclose(q, target))
                row.append(float(quant[k[0]]) if k.size else float("nan"))
            table.rows.append(row)
    return table
