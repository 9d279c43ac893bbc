"""The findings channel: stored in a dataset's attrs as JSON, through netCDF, rendered one line each."""

import numpy as np
import xarray as xr

from fmuq import findings
from fmuq.findings import Finding


def test_store_roundtrip_through_netcdf(tmp_path):
    ds = xr.Dataset({"mean": (("time",), np.zeros(3))}, coords={"time": [0.0, 0.5, 1.0]})
    a = Finding("loo", "LOO error 0.3 > 0.01", "raise the order", output="y", time=0.5, value=0.3, limit=0.01)
    b = Finding("design", "condition number inf", value=float("inf"))
    findings.store(ds.attrs, [a], checked=["loo", "design"])
    findings.store(ds.attrs, [b, a])                      # a again: kept once
    ds.to_netcdf(tmp_path / "s.nc")
    back = xr.load_dataset(tmp_path / "s.nc")
    got = findings.load(back.attrs)
    assert got == [a, b]
    assert np.isinf(got[1].value)
    assert findings.checks(back.attrs) == ["loo", "design"]
    assert back.attrs["warnings"].splitlines() == [a.line(), b.line()]
    assert a.line() == "[loo] y at t = 0.5 s: LOO error 0.3 > 0.01; raise the order"


def test_verdict_none_only_when_checked():
    attrs: dict = {}
    assert findings.verdict(attrs).startswith("Not checked")
    findings.store(attrs, [], checked=["loo"])
    assert findings.verdict(attrs) == "None. (checked: loo)"
    assert findings.lines(attrs) == []
    findings.store(attrs, [Finding("survivors", "3 of 15 runs failed")])
    assert findings.verdict(attrs) is None and findings.lines(attrs) == ["[survivors] 3 of 15 runs failed"]
    assert findings.lines({"warnings": "old text\n"}) == ["old text"]   # statistics of an older fmuq


def test_collect_carries_results_findings_into_statistics():
    results, stats = {}, {}
    findings.store(results, [Finding("numerical_error", "error 20 % of the std", output="x", time=1.0)],
                   checked=["numerical_error", "reuse"])
    findings.store(stats, [], checked=["loo"])
    findings.collect(stats, results)
    assert findings.checks(stats) == ["loo", "numerical_error", "reuse"]
    assert [f.check for f in findings.load(stats)] == ["numerical_error"]


def test_worst_names_the_worst_time_and_counts():
    t = np.linspace(0, 1, 5)
    v = np.array([np.nan, 0.02, 0.5, 0.001, 0.03])
    f = findings.worst("y", t, v, 0.01, "loo", "LOO error", "raise the order")
    assert (f.time, f.value, f.extra["times_exceeding"]) == (0.5, 0.5, 3)
    assert "0.5 > 0.01 (at 3 of 5 time(s))" in f.line()
    assert findings.worst("y", t, v, 1.0, "loo", "LOO error", "") is None
