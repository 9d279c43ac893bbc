"""A table of malformed studies and FMUs: each is refused before any run with one line, exit code 2.

Every case edits a good study (the OpenModelica Mass_Damper FMU, or a pythonfmu probe with Integer, String,
Boolean and Enumeration parameters) and runs `fmuq validate` in-process through fmuq.cli.main: exit code 2,
exactly one line on stderr starting "fmuq: error:", no traceback, and the fragments (the key or variable and
what would be valid) in that line. A few subprocess checks keep the real console honest, and the last tests
check that what *is* accepted means exactly what it says (no silent coercion).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from conftest import REPO, build_pythonfmu
from fmuq.cli import main

GOOD = '''
[model]
fmu = "Mass_Damper.fmu"
stop = 1.0
output_interval = 0.01

[parameters]
"damper.d" = 12.0

[uncertain.stiffness]
variable = "spring.c"
distribution = "uniform"
lower = 80.0
upper = 120.0

[uncertain.push]
variable = "f"
time = [0.0, 0.5, 1.0]
mean = [0.0, 1.0, 1.0]
std = [0.0, 0.1, 0.1]

[outputs]
variables = ["y"]

[method]
name = "montecarlo"

[execution]
executor = "serial"
'''

SCALAR = 'distribution = "uniform"\nlower = 80.0\nupper = 120.0'
INLINE = "time = [0.0, 0.5, 1.0]\nmean = [0.0, 1.0, 1.0]\nstd = [0.0, 0.1, 0.1]"
MC = 'name = "montecarlo"'


def _swap(old: str, new: str):
    def edit(text: str) -> str:
        assert old in text, old
        return text.replace(old, new)
    return edit


def _add(extra: str):
    return lambda text: text + extra


def _method(body: str):
    """The [method] table replaced by `body`."""
    return _swap(MC, body)


def _option(line: str, name: str = "montecarlo"):
    return _method(f'name = "{name}"\n{line}')


def _scalar(body: str):
    """The stiffness distribution replaced by `body`."""
    return _swap(SCALAR, body)


def _csv(content: str, name: str = "push.csv"):
    """The push input read from a CSV file with this content (written next to the study)."""
    def edit(text: str) -> str:
        edit.files = {name: content}
        return text.replace(INLINE, f'table = "{name}"')
    return edit


def _without_uncertain(text: str) -> str:
    return text[:text.index("[uncertain.stiffness]")] + text[text.index("[outputs]"):]


# (id, edit of the good study text, fragments of the one-line message)
STUDY_CASES = [
    # ---- the cases of the first CLI test table
    ("toml-syntax", _swap("stop = 1.0", "stop = = 1.0"), ["invalid TOML", "line"]),
    ("unknown-top-table", _swap("[outputs]", "[outptus]"), ["unknown key 'outptus'", "did you mean 'outputs'"]),
    ("unknown-model-key", _swap("stop = 1.0", "stpo = 1.0"), ["[model]", "'stpo'", "did you mean 'stop'"]),
    ("missing-fmu", _swap('"Mass_Damper.fmu"', '"Nope.fmu"'), ["[model] fmu", "Nope.fmu", "not found"]),
    ("stop-before-start", _swap("stop = 1.0", "stop = 1.0\nstart = 2.0"), ["[model] stop", "must be > start"]),
    ("bad-fmi-type", _swap("stop = 1.0", 'stop = 1.0\nfmi_type = "CoSim"'),
     ["[model] fmi_type", "did you mean 'CoSimulation'", "ModelExchange"]),
    ("solver-for-cs", _swap("stop = 1.0", 'stop = 1.0\nsolver = "CVode"'),
     ["[model] solver", '"ModelExchange" only']),
    ("unknown-variable", _swap('"spring.c"', '"spring.k"'),
     ["[uncertain.stiffness]", "'spring.k'", "closest", "'spring.c'"]),
    ("output-not-settable", _swap('variable = "spring.c"', 'variable = "y"'),
     ["[uncertain.stiffness]", "'y' cannot be set", "causality 'output'"]),
    ("calculated-parameter", _swap('variable = "spring.c"', 'variable = "spring.flange_b.s"'),
     ["'spring.flange_b.s' cannot be set", "calculatedParameter"]),
    ("local-without-start", _swap('variable = "spring.c"', 'variable = "mass.a"'),
     ["'mass.a' cannot be set", "local variable"]),
    ("support-below-min", _swap("lower = 80.0", "lower = -10.0"),
     ["[uncertain.stiffness]", "uniform support [-10, 120]", "below 'spring.c'", "min = 0"]),
    ("normal-tail-below-min", _scalar('distribution = "normal"\nmean = 1.0\nstd = 0.8'),
     ["normal support [-inf, inf]", "probability 0.106 below 'spring.c'", "min = 0"]),
    ("unknown-distribution", _swap('"uniform"', '"unifrom"'),
     ["[uncertain.stiffness] distribution", "did you mean 'uniform'", "lognormal"]),
    ("missing-distribution-parameter", _swap("upper = 120.0\n", ""), ["[uncertain.stiffness]", "upper"]),
    ("misspelt-distribution-parameter", _swap("upper = 120.0", "uper = 120.0"),
     ["[uncertain.stiffness]", "'uper'", "did you mean 'upper'"]),
    ("no-distribution", _swap('distribution = "uniform"\n', ""), ["missing key 'distribution'", "uniform"]),
    ("empty-uncertain", _swap('variable = "spring.c"\n' + SCALAR + "\n", ""),
     ["[uncertain.stiffness]", "missing key 'distribution'"]),
    ("table-not-monotonic", _swap("time = [0.0, 0.5, 1.0]", "time = [0.0, 0.6, 0.5]"),
     ["[uncertain.push]", "strictly increasing", "0.5 follows 0.6"]),
    ("table-short", _swap("time = [0.0, 0.5, 1.0]", "time = [0.0, 0.5, 0.9]"),
     ["[uncertain.push]", "covers [0, 0.9]", "[0, 1]"]),
    ("table-lengths", _swap("std = [0.0, 0.1, 0.1]", "std = [0.0, 0.1]"), ["'std' has 2 values", "'time' has 3"]),
    ("table-negative-std", _swap("std = [0.0, 0.1, 0.1]", "std = [0.0, -0.1, 0.1]"),
     ["[uncertain.push] std", ">= 0"]),
    ("table-on-parameter", _swap('variable = "f"', 'variable = "damper.d"'),
     ["[uncertain.push]", "'damper.d' has causality 'parameter'", "inputs: f"]),
    ("table-with-distribution", _swap('variable = "f"', 'variable = "f"\ndistribution = "normal"'),
     ["[uncertain.push]", "takes no 'distribution'"]),
    ("table-csv-missing", _swap(INLINE, 'table = "missing.csv"'), ["[uncertain.push] table", "missing.csv",
                                                                   "not found"]),
    ("kl-zero-modes", _add("[uncertain.push.kl]\ncorrelation_time = 0.1\nmodes = 0\n"),
     ["[uncertain.push].kl modes", "integer >= 1"]),
    ("unknown-method", _swap(MC, 'name = "montecarl"'), ["[method] name", "did you mean 'montecarlo'",
                                                         "collocation"]),
    ("unknown-method-option", _option("sampels = 10"), ["[method] (montecarlo)", "'sampels'",
                                                         "did you mean 'samples'"]),
    ("bad-executor", _swap('executor = "serial"', 'executor = "threads"'),
     ["[execution] executor", "'threads'", "serial, processes, dask"]),
    ("zero-workers", _swap('executor = "serial"', "workers = 0"), ["[execution] workers", "integer in [1, 4096]"]),
    ("scheduler-without-dask", _swap('executor = "serial"', 'scheduler = "tcp://x:8786"'),
     ["[execution] scheduler", "needs executor = \"dask\""]),
    ("negative-timeout", _swap('executor = "serial"', "timeout = -1"), ["[execution] timeout", "> 0"]),
    ("unknown-output", _swap('variables = ["y"]', 'variables = ["y", "mass.vv"]'),
     ["[outputs] variables 'mass.vv'", "closest", "'mass.v'"]),
    ("duplicate-output", _swap('variables = ["y"]', 'variables = ["y", "y"]'), ["'y' is listed twice"]),
    ("fixed-wrong-type", _swap('"damper.d" = 12.0', '"damper.d" = "twelve"'),
     ["[parameters] 'damper.d'", "finite number", "'twelve'"]),
    ("fixed-out-of-range", _swap('"damper.d" = 12.0', '"damper.d" = -1.0'),
     ["[parameters] 'damper.d'", "outside 'damper.d''s range [0, inf]"]),
    ("set-twice", _swap('"damper.d" = 12.0', '"spring.c" = 1.0'),
     ["[uncertain.stiffness]", "'spring.c' is already set in [parameters]"]),
    ("name-collides-with-output", _swap("[uncertain.stiffness]", "[uncertain.y]"),
     ["[uncertain.y]", "'y' collides with the output 'y'"]),
    ("reserved-name", _swap("[uncertain.stiffness]", "[uncertain.status]"),
     ["[uncertain.status]", "'status' collides with a reserved name"]),
    ("missing-method", _swap('[method]\n' + MC, ""), ["missing table [method]"]),

    # ---- strict types: no string, boolean or float is turned into something else
    ("upper-as-string", _swap("upper = 120.0", 'upper = "10500"'),
     ["[uncertain.stiffness] upper", "finite number", "'10500'"]),
    ("std-as-string", _scalar('distribution = "normal"\nmean = 100.0\nstd = "0.05"'),
     ["[uncertain.stiffness] std", "finite number", "'0.05'"]),
    ("lower-as-bool", _swap("lower = 80.0", "lower = true"), ["[uncertain.stiffness] lower", "got True"]),
    ("lower-nan", _swap("lower = 80.0", "lower = nan"), ["[uncertain.stiffness] lower", "finite number"]),
    ("upper-inf", _swap("upper = 120.0", "upper = inf"), ["[uncertain.stiffness] upper", "finite number"]),
    ("lower-as-array", _swap("lower = 80.0", "lower = [80.0]"), ["[uncertain.stiffness] lower", "[80.0]"]),
    ("mean-as-string-array", _swap("mean = [0.0, 1.0, 1.0]", 'mean = ["0", "1", "1"]'),
     ["[uncertain.push] mean", "array of numbers"]),
    ("std-with-a-string", _swap("std = [0.0, 0.1, 0.1]", 'std = [0.0, "0.1", 0.1]'),
     ["[uncertain.push] std", "array of numbers"]),
    ("std-with-a-bool", _swap("std = [0.0, 0.1, 0.1]", "std = [0.0, true, 0.1]"),
     ["[uncertain.push] std", "array of numbers"]),
    ("time-with-nan", _swap("time = [0.0, 0.5, 1.0]", "time = [0.0, nan, 1.0]"),
     ["[uncertain.push]", "'time' contains non-finite values"]),
    ("mean-with-inf", _swap("mean = [0.0, 1.0, 1.0]", "mean = [0.0, inf, 1.0]"),
     ["[uncertain.push]", "'mean' contains non-finite values"]),
    ("time-as-string", _swap("time = [0.0, 0.5, 1.0]", 'time = "0, 0.5, 1"'),
     ["[uncertain.push] time", "array of numbers"]),
    ("repeated-time-point", _swap(INLINE, "time = [0.0, 0.5, 0.5, 1.0]\nmean = [0.0, 1.0, 2.0, 1.0]\n"
                                          "std = [0.0, 0.1, 0.1, 0.1]"),
     ["[uncertain.push]", "strictly increasing", "time[2] = 0.5 follows 0.5"]),
    ("single-time-point", _swap(INLINE, "time = [0.0]\nmean = [0.0]\nstd = [0.0]"),
     ["[uncertain.push]", "at least 2 time points"]),
    ("fixed-as-bool", _swap('"damper.d" = 12.0', '"damper.d" = true'), ["[parameters] 'damper.d'", "True"]),
    ("fixed-nan", _swap('"damper.d" = 12.0', '"damper.d" = nan'), ["[parameters] 'damper.d'", "finite number"]),
    ("fixed-inf", _swap('"damper.d" = 12.0', '"damper.d" = -inf'), ["[parameters] 'damper.d'", "finite number"]),
    ("fixed-array", _swap('"damper.d" = 12.0', '"damper.d" = [12.0]'),
     ["[parameters] 'damper.d'", "number, boolean or string"]),
    ("fixed-quoted-and-dotted", _swap('"damper.d" = 12.0', '"damper.d" = 12.0\ndamper.d = 13.0'),
     ["[parameters] 'damper.d'", "given twice", "quoted", "dotted"]),
    ("uncertain-quoted-and-dotted", _add('[uncertain."mass.m"]\ndistribution = "uniform"\nlower = 0.9\nupper = 1.1\n'
                                         '[uncertain.mass.m]\ndistribution = "uniform"\nlower = 0.8\nupper = 1.2\n'),
     ["[uncertain.mass.m]", "given twice"]),
    ("inputs-quoted-and-dotted", _add('[inputs."a.b"]\ntime = [0.0, 1.0]\nvalues = [0.0, 0.0]\n'
                                      '[inputs.a.b]\ntime = [0.0, 1.0]\nvalues = [1.0, 1.0]\n'),
     ["[inputs.a.b]", "given twice"]),
    ("model-stop-as-string", _swap("stop = 1.0", 'stop = "1.0"'), ["[model] stop", "finite number", "'1.0'"]),
    ("model-stop-nan", _swap("stop = 1.0", "stop = nan"), ["[model] stop", "finite number"]),
    ("model-stop-inf", _swap("stop = 1.0", "stop = inf"), ["[model] stop", "finite number"]),
    ("model-start-bool", _swap("stop = 1.0", "stop = 1.0\nstart = false"), ["[model] start", "False"]),
    ("interval-zero", _swap("output_interval = 0.01", "output_interval = 0.0"), ["[model] output_interval", "> 0"]),
    ("interval-negative", _swap("output_interval = 0.01", "output_interval = -0.01"),
     ["[model] output_interval", "> 0"]),
    ("interval-too-long", _swap("output_interval = 0.01", "output_interval = 2.0"),
     ["[model] output_interval", "longer than stop - start"]),
    ("interval-as-string", _swap("output_interval = 0.01", 'output_interval = "0.01"'),
     ["[model] output_interval", "finite number"]),
    ("fmu-as-number", _swap('fmu = "Mass_Damper.fmu"', "fmu = 5"), ["[model] fmu", "non-empty string"]),
    ("fmu-empty", _swap('fmu = "Mass_Damper.fmu"', 'fmu = ""'), ["[model] fmu", "non-empty string"]),
    ("fmu-with-nul", _swap('fmu = "Mass_Damper.fmu"', 'fmu = "Mass\\u0000Damper.fmu"'), ["[model] fmu", "NUL"]),
    ("fmi-type-number", _swap("stop = 1.0", "stop = 1.0\nfmi_type = 2"), ["[model] fmi_type", "non-empty string"]),
    ("tolerance-zero", _swap("stop = 1.0", "stop = 1.0\ntolerance = 0.0"), ["[model] tolerance", "> 0"]),
    ("tolerance-not-relative", _swap("stop = 1.0", "stop = 1.0\ntolerance = 5.0"),
     ["[model] tolerance", "relative tolerance", "(0, 1)"]),
    ("tolerance-as-string", _swap("stop = 1.0", 'stop = 1.0\ntolerance = "1e-6"'),
     ["[model] tolerance", "finite number"]),
    ("step-size-for-cs", _swap("stop = 1.0", "stop = 1.0\nstep_size = 0.001"),
     ["[model] step_size", '"ModelExchange" only']),
    ("unknown-solver", _swap("stop = 1.0", 'stop = 1.0\nfmi_type = "ModelExchange"\nsolver = "RK4"'),
     ["[model] solver", "'RK4'", "CVode, Euler"]),
    ("euler-step-not-dividing", _swap("stop = 1.0", 'stop = 1.0\nfmi_type = "ModelExchange"\nsolver = "Euler"\n'
                                                    "step_size = 0.003"),
     ["[model] step_size", "multiple of step_size 0.003"]),
    ("model-not-a-table", lambda t: "model = 5\n" + t[t.index("[parameters]"):], ["[model]", "must be a table"]),
    ("missing-model", lambda t: t[t.index("[parameters]"):], ["missing table [model]"]),
    ("missing-outputs", _swap('[outputs]\nvariables = ["y"]', ""), ["missing table [outputs]"]),
    ("missing-fmu-key", _swap('fmu = "Mass_Damper.fmu"\n', ""), ["[model]", "missing key 'fmu'"]),
    ("model-key-case", _swap("stop = 1.0", "Stop = 1.0"), ["[model]", "'Stop'", "did you mean 'stop'"]),
    ("huge-output-grid", _swap("stop = 1.0\noutput_interval = 0.01", "stop = 1e9\noutput_interval = 0.001"),
     ["[model] output_interval", "1e+12 output times", "GiB per output and run", "at most"]),
    ("results-beyond-memory", lambda t: t.replace("stop = 1.0\noutput_interval = 0.01", "stop = 40.0\n"
                                                  "output_interval = 1e-6").replace("[0.0, 0.5, 1.0]",
                                                                                    "[0.0, 0.5, 40.0]"),
     ["1001 runs x 40000001 times x 1 outputs", "of memory", "is available", "output_interval"]),

    # ---- variables: names, case, causality, types
    ("variable-case-only", _swap('variable = "spring.c"', 'variable = "Spring.C"'),
     ["[uncertain.stiffness]", "'Spring.C' is not in", "closest: 'spring.c'"]),
    ("fixed-variable-case-only", _swap('"damper.d" = 12.0', '"Damper.D" = 12.0'),
     ["[parameters] 'Damper.D'", "closest: 'damper.d'"]),
    ("output-case-only", _swap('variables = ["y"]', 'variables = ["Y"]'), ["[outputs] variables 'Y'",
                                                                            "closest: 'y'"]),
    ("fixed-unknown-variable", _swap('"damper.d" = 12.0', '"damper.dd" = 12.0'),
     ["[parameters] 'damper.dd'", "not in Mass_Damper.fmu", "'damper.d'"]),
    ("fixed-on-output", _swap('"damper.d" = 12.0', 'y = 1.0'), ["[parameters] 'y'", "cannot be set"]),
    ("fixed-inline-table", _swap('"damper.d" = 12.0', 'damper = { d = 12.0, e = 1.0 }'),
     ["[parameters] 'damper.e'", "not in Mass_Damper.fmu"]),
    ("uncertain-variable-number", _swap('variable = "spring.c"', "variable = 5"),
     ["[uncertain.stiffness]", "variable must be a non-empty string", "5"]),
    ("uncertain-variable-empty", _swap('variable = "spring.c"', 'variable = ""'),
     ["[uncertain.stiffness]", "variable must be a non-empty string"]),
    ("uncertain-not-a-table", _add("[uncertain]\nextra = 5\n"), ["[uncertain.extra]", "must be a table"]),
    ("uncertain-kl-on-scalar", _swap("upper = 120.0", "upper = 120.0\nkl = { modes = 2 }"),
     ["[uncertain.stiffness]", "unknown key 'kl'"]),
    ("table-output-variable", _swap('variable = "f"', 'variable = "y"'),
     ["[uncertain.push]", "'y' has causality 'output'", "a time table needs an input"]),
    ("no-uncertain-quantity", _without_uncertain,
     ["[uncertain]", "no uncertain quantity", "add an [uncertain.<name>] table"]),

    # ---- distributions
    ("distribution-number", _swap('distribution = "uniform"', "distribution = 5"),
     ["[uncertain.stiffness] distribution", "non-empty string"]),
    ("distribution-empty", _swap('distribution = "uniform"', 'distribution = ""'),
     ["[uncertain.stiffness] distribution", "non-empty string"]),
    ("distribution-case", _swap('distribution = "uniform"', 'distribution = "Uniform"'),
     ["[uncertain.stiffness] distribution", "did you mean 'uniform'"]),
    ("normal-std-zero", _scalar('distribution = "normal"\nmean = 100.0\nstd = 0.0'),
     ["[uncertain.stiffness]", "std must be > 0"]),
    ("normal-std-negative", _scalar('distribution = "normal"\nmean = 100.0\nstd = -1.0'),
     ["[uncertain.stiffness]", "std must be > 0"]),
    ("uniform-reversed", _scalar('distribution = "uniform"\nlower = 120.0\nupper = 80.0'),
     ["[uncertain.stiffness]", "lower must be < upper"]),
    ("uniform-empty", _scalar('distribution = "uniform"\nlower = 80.0\nupper = 80.0'),
     ["[uncertain.stiffness]", "lower must be < upper"]),
    ("beta-alpha-zero", _scalar('distribution = "beta"\nalpha = 0.0\nbeta = 2.0\nlower = 80.0\nupper = 120.0'),
     ["[uncertain.stiffness]", "alpha must be > 0"]),
    ("beta-missing-lower", _scalar('distribution = "beta"\nalpha = 2.0\nbeta = 2.0\nupper = 120.0'),
     ["[uncertain.stiffness]", "missing", "lower"]),
    ("gamma-shape-negative", _scalar('distribution = "gamma"\nshape = -1.0\nscale = 1.0\nloc = 80.0'),
     ["[uncertain.stiffness]", "shape must be > 0"]),
    ("gamma-loc-string", _scalar('distribution = "gamma"\nshape = 2.0\nscale = 1.0\nloc = "80"'),
     ["[uncertain.stiffness] loc", "finite number"]),
    ("lognormal-sigma-zero", _scalar('distribution = "lognormal"\nmu = 4.6\nsigma = 0.0'),
     ["[uncertain.stiffness]", "sigma must be > 0"]),
    ("lognormal-unknown-key", _scalar('distribution = "lognormal"\nmu = 4.6\nsigma = 0.1\nmean = 1.0'),
     ["[uncertain.stiffness]", "unknown key 'mean'"]),
    ("scipy-unknown-dist", _scalar('distribution = "scipy"\ndist = "nonexistent"'),
     ["[uncertain.stiffness]", "'nonexistent' is not a continuous distribution"]),
    ("scipy-bad-germ", _scalar('distribution = "scipy"\ndist = "norm"\nloc = 100.0\ngerm = "cauchy"'),
     ["[uncertain.stiffness]", "germ must be 'uniform' or 'normal'"]),
    ("scipy-dist-number", _scalar('distribution = "scipy"\ndist = 5'),
     ["[uncertain.stiffness] dist", "non-empty string"]),
    ("scipy-shape-string", _scalar('distribution = "scipy"\ndist = "weibull_min"\nc = "2"\nloc = 80.0'),
     ["[uncertain.stiffness] c", "finite number"]),
    ("scipy-shape-nan", _scalar('distribution = "scipy"\ndist = "weibull_min"\nc = nan\nloc = 80.0'),
     ["[uncertain.stiffness] c", "finite number"]),

    # ---- input tables from CSV files
    ("csv-and-inline", _swap(INLINE, 'table = "push.csv"\n' + INLINE),
     ["[uncertain.push]", "either 'table'", "not both"]),
    ("csv-path-number", _swap(INLINE, "table = 5"), ["[uncertain.push] table", "non-empty string"]),
    ("csv-missing-column", _csv("time,mean\n0,0\n1,1\n"), ["[uncertain.push] table", "lacks column(s) std"]),
    ("csv-not-a-number", _csv("time,mean,std\n0,0,0\n1,one,0.1\n"), ["push.csv: data row 2", "'one'"]),
    ("csv-ragged-row", _csv("time,mean,std\n0,0,0\n1,1\n"), ["push.csv: data row 2 has 2 columns", "expected 3"]),
    ("csv-empty", _csv("# only a comment\n"), ["[uncertain.push] table", "is empty"]),
    ("csv-repeated-time", _csv("0,0,0\n0.5,1,0.1\n0.5,2,0.1\n1,1,0.1\n"),
     ["[uncertain.push]", "strictly increasing", "0.5 follows 0.5"]),
    ("csv-nan", _csv("0,0,0\n0.5,nan,0.1\n1,1,0.1\n"), ["[uncertain.push]", "'mean' contains non-finite"]),
    ("csv-negative-std", _csv("0,0,0\n0.5,1,-0.1\n1,1,0.1\n"), ["[uncertain.push] std", ">= 0"]),
    ("csv-short", _csv("0,0,0\n0.5,1,0.1\n"), ["[uncertain.push]", "covers [0, 0.5]"]),
    ("csv-is-a-folder", _swap(INLINE, 'table = "."'), ["[uncertain.push] table", "cannot be read", "CSV file"]),
    ("table-unknown-key", _swap("std = [0.0, 0.1, 0.1]", "std = [0.0, 0.1, 0.1]\nstdev = 1.0"),
     ["[uncertain.push]", "unknown key 'stdev'", "did you mean 'std'"]),
    ("table-missing-std", _swap("std = [0.0, 0.1, 0.1]", ""), ["[uncertain.push]", "missing key 'std'"]),

    # ---- Karhunen-Loeve
    ("kl-correlation-zero", _add("[uncertain.push.kl]\ncorrelation_time = 0.0\nmodes = 2\n"),
     ["[uncertain.push].kl correlation_time", "> 0"]),
    ("kl-correlation-string", _add('[uncertain.push.kl]\ncorrelation_time = "0.1"\nmodes = 2\n'),
     ["[uncertain.push].kl correlation_time", "finite number"]),
    ("kl-correlation-nan", _add("[uncertain.push.kl]\ncorrelation_time = nan\nmodes = 2\n"),
     ["[uncertain.push].kl correlation_time", "finite number"]),
    ("kl-modes-float", _add("[uncertain.push.kl]\ncorrelation_time = 0.1\nmodes = 2.5\n"),
     ["[uncertain.push].kl modes", "integer"]),
    ("kl-too-many-modes", _add("[uncertain.push.kl]\ncorrelation_time = 0.1\nmodes = 1000\n"),
     ["[uncertain.push].kl", "n_modes must be an integer in [1,"]),
    ("kl-unknown-kernel", _add('[uncertain.push.kl]\nkernel = "gaussian"\ncorrelation_time = 0.1\nmodes = 2\n'),
     ["[uncertain.push].kl kernel", "'gaussian'", "squared_exponential"]),
    ("kl-unknown-key", _add("[uncertain.push.kl]\ncorrelation_time = 0.1\nmode = 2\n"),
     ["[uncertain.push].kl", "'mode'", "did you mean 'modes'"]),
    ("kl-missing-modes", _add("[uncertain.push.kl]\ncorrelation_time = 0.1\n"),
     ["[uncertain.push].kl", "missing key 'modes'"]),
    ("kl-not-a-table", _swap("std = [0.0, 0.1, 0.1]", "std = [0.0, 0.1, 0.1]\nkl = 5"),
     ["[uncertain.push].kl", "must be a table"]),

    # ---- deterministic inputs
    ("inputs-unknown-key", _add("[inputs.f]\ntime = [0.0, 1.0]\nvalue = [0.0, 1.0]\n"),
     ["[inputs.f]", "'value'", "did you mean 'values'"]),
    ("inputs-lengths", _add("[inputs.f]\ntime = [0.0, 1.0]\nvalues = [0.0, 1.0, 2.0]\n"),
     ["[inputs.f]", "'values' has 3 values"]),
    ("inputs-not-an-input", _add("[inputs.y]\ntime = [0.0, 1.0]\nvalues = [0.0, 1.0]\n"),
     ["[inputs.y]", "causality 'output'"]),
    ("inputs-and-uncertain", _add("[inputs.f]\ntime = [0.0, 1.0]\nvalues = [0.0, 1.0]\n"),
     ["[uncertain.push]", "'f' is already set in [inputs.f]"]),
    ("inputs-bool-values", _add("[inputs.f]\ntime = [0.0, 1.0]\nvalues = [false, true]\n"),
     ["[inputs.f] values", "array of numbers"]),

    # ---- outputs
    ("outputs-string", _swap('variables = ["y"]', 'variables = "y"'), ["[outputs] variables", "non-empty array"]),
    ("outputs-empty", _swap('variables = ["y"]', "variables = []"), ["[outputs] variables", "non-empty array"]),
    ("outputs-number", _swap('variables = ["y"]', "variables = [1]"), ["[outputs] variables", "non-empty array"]),
    ("outputs-unknown-key", _swap('variables = ["y"]', 'names = ["y"]'), ["[outputs]", "unknown key 'names'"]),

    # ---- the method and every option, checked before the first run
    ("method-name-number", _swap(MC, "name = 5"), ["[method] name", "non-empty string"]),
    ("method-missing-name", _swap(MC, "runs = 10"), ["[method]", "missing key 'name'"]),
    ("method-not-a-table", lambda t: 'method = "x"\n' + t.replace("[method]\n" + MC, ""),
     ["[method]", "must be a table"]),
    ("points-float", _option("points = 7.5", "collocation"), ["[method] points", "an integer", "7.5"]),
    ("points-string", _option('points = "ten"', "collocation"), ["[method] points", "an integer", "'ten'"]),
    ("points-too-few", _option("terms = 6\npoints = 3", "collocation"),
     ["[method] points", "3 points cannot fit 6 terms", "points >= 6"]),
    ("order-negative", _option("order = -1", "collocation"), ["[method] order", "integer in [1, 100]", "-1"]),
    ("order-zero", _option("order = 0", "collocation"), ["[method] order", "integer in [1, 100]"]),
    ("order-float", _option("order = 2.0", "collocation"), ["[method] order", "an integer", "2.0"]),
    ("order-bool", _option("order = true", "collocation"), ["[method] order", "an integer", "True"]),
    ("oversampling-nan", _option("oversampling = nan", "collocation"), ["[method] oversampling", "finite"]),
    ("oversampling-below-one", _option("oversampling = 0.5", "collocation"),
     ["[method] oversampling", "in [1, 1e+06]"]),
    ("oversampling-string", _option('oversampling = "3"', "collocation"), ["[method] oversampling", "'3'"]),
    ("seed-negative", _option("seed = -1"), ["[method] seed", "an integer in [0,", "-1"]),
    ("seed-float", _option("seed = 1.5"), ["[method] seed", "an integer"]),
    ("seed-bool", _option("seed = true"), ["[method] seed", "an integer"]),
    ("runs-float", _option("runs = 1e9"), ["[method] runs", "an integer", "1000000000.0"]),
    ("runs-huge", _option("runs = 1_000_000_000"), ["[method] runs", "in [2, 10000000]"]),
    ("runs-one", _option("runs = 1"), ["[method] runs", "in [2, 10000000]", "got 1"]),
    ("runs-bool", _option("runs = true"), ["[method] runs", "an integer"]),
    ("nominal-string", _option('nominal = "no"'), ["[method] nominal", "true or false", "'no'"]),
    ("nominal-int", _option("nominal = 0"), ["[method] nominal", "true or false"]),
    ("samples-zero", _option("samples = 0"), ["[method] samples", "integer in [2, 1000000]"]),
    ("samples-huge", _option("samples = 100_000_000"), ["[method] samples", "integer in [2, 1000000]"]),
    ("samples-float", _option("samples = 4000.5"), ["[method] samples", "an integer"]),
    ("quantile-above-one", _option("quantiles = [1.5]"), ["[method] quantiles", "numbers in [0, 1]", "[1.5]"]),
    ("quantiles-empty", _option("quantiles = []"), ["[method] quantiles", "non-empty"]),
    ("quantiles-repeated", _option("quantiles = [0.5, 0.5]"), ["[method] quantiles", "distinct"]),
    ("quantiles-scalar", _option("quantiles = 0.5"), ["[method] quantiles", "array"]),
    ("quantiles-bool", _option("quantiles = [true]"), ["[method] quantiles", "[True]"]),
    ("quantiles-nan", _option("quantiles = [nan]"), ["[method] quantiles", "[nan]"]),
    ("grid-points-zero", _option("grid_points = 0"), ["[method] grid_points", "integer in [2, 10000]"]),
    ("grid-points-huge", _option("grid_points = 100000000"), ["[method] grid_points", "integer in [2, 10000]"]),
    ("grid-points-one", _option("grid_points = 1"), ["[method] grid_points", "got 1"]),
    ("confidence-two", _option("confidence = 2.0"), ["[method] confidence", "(0, 1)", "2.0"]),
    ("confidence-zero", _option("confidence = 0.0"), ["[method] confidence", "(0, 1)"]),
    ("confidence-one", _option("confidence = 1.0"), ["[method] confidence", "(0, 1)"]),
    ("confidence-string", _option('confidence = "0.95"'), ["[method] confidence", "'0.95'"]),
    ("pdf-time-after-stop", _option("pdf_times = [5.0]"),
     ["[method] pdf_times", "5 s is outside the simulated interval [0, 1] s"]),
    ("pdf-time-before-start", _option("pdf_times = [-0.1]"), ["[method] pdf_times", "-0.1 s is outside"]),
    ("pdf-times-scalar", _option("pdf_times = 0.5"), ["[method] pdf_times", "an array of times"]),
    ("pdf-times-nan", _option("pdf_times = [nan]"), ["[method] pdf_times", "an array of times"]),
    ("pdf-times-string", _option('pdf_times = ["0.5"]'), ["[method] pdf_times", "an array of times"]),
    ("rule-unknown", _option('rule = "sobl"', "collocation"), ["[method] rule", "hammersley", "'sobl'"]),
    ("basis-unknown", _option('basis = "totl"', "collocation"), ["[method] basis", "total, tensor, hyperbolic"]),
    ("sampling-unknown", _option('sampling = "rand"'), ["[method] sampling", "random, sobol, halton, lhs"]),
    ("q-zero", _option('basis = "hyperbolic"\norder = 3\nq = 0.0', "collocation"), ["[method] q", "(0, 1]"]),
    ("q-above-one", _option('basis = "hyperbolic"\norder = 3\nq = 1.5', "collocation"), ["[method] q", "(0, 1]"]),
    ("q-without-hyperbolic", _option("q = 0.5", "collocation"), ["[method] q", "basis = \"hyperbolic\" only"]),
    ("terms-and-order", _option("terms = 6\norder = 2", "collocation"), ["[method] order", "terms or order"]),
    ("points-and-oversampling", _option("points = 20\noversampling = 2.0", "collocation"),
     ["[method] oversampling", "points or oversampling"]),
    ("terms-with-tensor", _option('terms = 6\nbasis = "tensor"', "collocation"),
     ["[method] terms", "total-order basis only"]),
    ("points-with-gauss", _option('rule = "gauss"\npoints = 20', "collocation"),
     ["[method] points", "tensor Gauss nodes"]),
    ("terms-not-total-order", _option("terms = 4", "collocation"), ["[method] terms", "4"]),
    ("design-matrix-too-big", _option('order = 100\nbasis = "tensor"', "collocation"),
     ["[method] order", "design matrix", "GiB"]),
    ("step-zero", _option("step = 0.0", "linear"), ["[method] step", "(0, 10]"]),
    ("step-negative", _option("step = -1.0", "linear"), ["[method] step", "(0, 10]"]),
    ("step-huge", _option("step = 20.0", "linear"), ["[method] step", "(0, 10]"]),
    ("step-string", _option('step = "1"', "linear"), ["[method] step", "'1'"]),
    ("step-leaves-support", _option("step = 3.0", "linear"),
     ["[method] step", "3 sigma leaves the support of germ 'stiffness'"]),
    ("second-order-string", _option('second_order = "yes"', "linear"), ["[method] second_order", "true or false"]),
    ("second-order-int", _option("second_order = 1", "linear"), ["[method] second_order", "true or false"]),
    ("option-of-another-method", _option("runs = 10", "linear"), ["[method] (linear)", "unknown key 'runs'"]),

    # ---- keys other tables added: sparse solvers, preflight, drivers, correlation, design loads
    ("solver-unknown", _option('solver = "lasso"', "collocation"), ["[method] solver", "ols, lars, omp"]),
    ("sparse-string", _option('sparse = "yes"', "collocation"), ["[method] sparse", "true or false"]),
    ("sparse-without-points", _option("sparse = true", "collocation"), ["[method] points", "sparse solver needs"]),
    ("sparse-with-terms", _option('solver = "omp"\npoints = 40\nterms = 6', "collocation"),
     ["[method] terms", "dense basis"]),
    ("sparse-with-gauss", _option('solver = "lars"\npoints = 40\nrule = "gauss"', "collocation"),
     ["[method] rule", "tensor grid"]),
    ("sparse-with-oversampling", _option("sparse = true\noversampling = 2.0", "collocation"),
     ["[method] oversampling", "not oversampling"]),
    ("per-time-string", _option('sparse = true\npoints = 40\nper_time = "no"', "collocation"),
     ["[method] per_time", "true or false"]),
    ("per-time-dense", _option("per_time = false", "collocation"), ["[method] per_time", "sparse solvers"]),
    ("communication-step-not-dividing", _swap("output_interval = 0.01", "output_interval = 0.01\n"
                                                                           "communication_step = 0.003"),
     ["[model] communication_step", "must divide output_interval"]),
    ("communication-step-string", _swap("output_interval = 0.01",
                                        'output_interval = 0.01\ncommunication_step = "0.005"'),
     ["[model] communication_step", "finite number"]),
    ("reuse-unknown", _swap('executor = "serial"', 'executor = "serial"\nreuse = "sometimes"'),
     ["[execution] reuse", "'sometimes'"]),
    ("check-numerics-string", _swap('executor = "serial"', 'executor = "serial"\ncheck_numerics = "no"'),
     ["[execution] check_numerics", "true or false"]),
    ("driver-unknown", _swap('executor = "serial"', 'executor = "serial"\ndriver = "fast"'),
     ["[execution] driver", "'fast'"]),
    ("correlation-not-symmetric", _add('[correlation]\nnames = ["stiffness", "push"]\n'
                                       "matrix = [[1.0, 0.5], [0.4, 1.0]]\n"), ["[correlation]"]),
    ("correlation-unknown-key", _add('[correlation]\nnames = ["stiffness"]\nmatrx = [[1.0]]\n'),
     ["[correlation]", "'matrx'", "did you mean 'matrix'"]),
    ("report-limit-unknown-output", _add("[report]\nlimits = { Y = 1.0 }\n"),
     ["[report] limits 'Y'", "did you mean 'y'"]),
    ("report-exceedance-above-one", _add("[report]\nexceedance = [1.5]\n"), ["[report] exceedance[0]", "(0, 1)"]),
    ("report-limit-string", _add('[report]\nlimits = { y = "1" }\n'), ["[report] limits 'y'", "finite number"]),

    # ---- execution
    ("workers-float", _swap('executor = "serial"', "workers = 2.0"), ["[execution] workers", "integer"]),
    ("workers-string", _swap('executor = "serial"', 'workers = "2"'), ["[execution] workers", "'2'"]),
    ("workers-huge", _swap('executor = "serial"', "workers = 100000"), ["[execution] workers", "[1, 4096]"]),
    ("workers-bool", _swap('executor = "serial"', "workers = true"), ["[execution] workers", "True"]),
    ("retries-negative", _swap('executor = "serial"', "retries = -1"), ["[execution] retries", "[0, 100]"]),
    ("retries-huge", _swap('executor = "serial"', "retries = 1000"), ["[execution] retries", "[0, 100]"]),
    ("timeout-zero", _swap('executor = "serial"', "timeout = 0"), ["[execution] timeout", "> 0"]),
    ("timeout-string", _swap('executor = "serial"', 'timeout = "10"'), ["[execution] timeout", "finite number"]),
    ("timeout-nan", _swap('executor = "serial"', "timeout = nan"), ["[execution] timeout", "finite number"]),
    ("recycle-zero", _swap('executor = "serial"', "recycle_after = 0"), ["[execution] recycle_after", ">= 1"]),
    ("block-size-zero", _swap('executor = "serial"', "block_size = 0"), ["[execution] block_size", "integer"]),
    ("block-size-float", _swap('executor = "serial"', "block_size = 1.5"), ["[execution] block_size", "1.5"]),
    ("executor-number", _swap('executor = "serial"', "executor = 5"), ["[execution] executor", "non-empty string"]),
    ("execution-unknown-key", _swap('executor = "serial"', "worker = 2"),
     ["[execution]", "'worker'", "did you mean 'workers'"]),

    # ---- results and the top level
    ("results-dir-number", _add("[results]\ndir = 5\n"), ["[results] dir", "non-empty string"]),
    ("results-dir-empty", _add('[results]\ndir = ""\n'), ["[results] dir", "non-empty string"]),
    ("results-unknown-key", _add('[results]\nfolder = "x"\n'), ["[results]", "unknown key 'folder'"]),
    ("results-dir-nul", _add('[results]\ndir = "a\\u0000b"\n'), ["[results] dir", "NUL"]),
    ("results-dir-is-a-file", _add('[results]\ndir = "Mass_Damper.fmu"\n'),
     ["[results] dir", "is a file, not a folder"]),
    ("results-dir-under-a-file", _add('[results]\ndir = "Mass_Damper.fmu/out"\n'),
     ["[results] dir", "is a file, not a folder"]),
    ("description-number", lambda t: "description = 5\n" + t, ["description", "must be a string"]),
]


@pytest.fixture(scope="module")
def md_folder(tmp_path_factory, mass_damper_fmu) -> Path:
    folder = tmp_path_factory.mktemp("malformed")
    shutil.copy(mass_damper_fmu, folder / "Mass_Damper.fmu")
    return folder


def run_cli(argv: list, capsys) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_line_error(code: int, err: str, fragments: list[str]) -> None:
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("fmuq: error: ") and "Traceback" not in err
    for fragment in fragments:
        assert fragment in lines[0], f"{fragment!r} not in {lines[0]!r}"


def test_the_table_is_large_and_distinct():
    names = [c[0] for c in STUDY_CASES + FMU_CASES + PROBE_CASES]
    assert len(names) == len(set(names)) and len(names) >= 150


def test_good_study_validates(md_folder, capsys):
    (md_folder / "good.toml").write_text(GOOD)
    code, out, err = run_cli(["validate", md_folder / "good.toml"], capsys)
    assert code == 0, err
    assert "spring.c ~ uniform" in out and "runs over 2 germ dimensions" in out and out.strip().endswith("ok")


@pytest.mark.parametrize("case", STUDY_CASES, ids=[c[0] for c in STUDY_CASES])
def test_malformed_study(md_folder, capsys, case):
    name, edit, fragments = case
    path = md_folder / f"{name}.toml"
    text = edit(GOOD)
    for file, content in getattr(edit, "files", {}).items():
        (md_folder / file).write_text(content)
    path.write_text(text, encoding="utf-8")
    code, _, err = run_cli(["validate", path], capsys)
    assert_one_line_error(code, err, fragments)
    assert str(path) in err or "invalid TOML" in err


def test_study_file_missing(tmp_path, capsys):
    code, _, err = run_cli(["validate", tmp_path / "absent.toml"], capsys)
    assert_one_line_error(code, err, ["absent.toml", "study file not found"])


def test_study_file_not_utf8(tmp_path, capsys):
    (tmp_path / "latin.toml").write_bytes(GOOD.encode() + b"# \xe9\xff\n")
    code, _, err = run_cli(["validate", tmp_path / "latin.toml"], capsys)
    assert_one_line_error(code, err, ["latin.toml", "cannot read the study file"])


def test_read_only_results_folder(md_folder, capsys):
    """A results folder this process cannot write in (here /sys, read-only even for root)."""
    if not Path("/sys").is_dir() or os.access("/sys", os.W_OK) and _writable("/sys"):
        pytest.skip("needs a folder this process cannot write in")
    path = md_folder / "readonly.toml"
    path.write_text(GOOD + '[results]\ndir = "/sys/fmuq-results"\n')
    for verb in ("validate", "run"):
        code, _, err = run_cli([verb, path, "--quiet"] if verb == "run" else [verb, path], capsys)
        assert_one_line_error(code, err, ["[results] dir", "cannot write in '/sys'", "a writable folder"])


def _writable(folder: str) -> bool:
    import tempfile
    try:
        with tempfile.TemporaryFile(dir=folder):
            return True
    except OSError:
        return False


def _copy_zip(src: Path, dest: Path, rename=None, drop=(), extra=None, replace=None) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w") as zout:
        for item in zin.infolist():
            if item.filename in drop:
                continue
            data = (replace or {}).get(item.filename, zin.read(item.filename))
            zout.writestr(rename(item.filename) if rename else item.filename, data)
        for name, data in (extra or {}).items():
            zout.writestr(name, data)
    return dest


def _corrupt_crc(src: Path, dest: Path) -> Path:
    data = bytearray(src.read_bytes())
    with zipfile.ZipFile(src) as archive:
        info = archive.getinfo("modelDescription.xml")
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra) + 100
    data[start:start + 8] = b"\x00\x01\x02\x03\x04\x05\x06\x07"
    dest.write_bytes(bytes(data))
    return dest


def _fmi1(src: Path, dest: Path) -> Path:
    with zipfile.ZipFile(src) as archive:
        xml = archive.read("modelDescription.xml").decode()
    assert 'fmiVersion="2.0"' in xml
    return _copy_zip(src, dest, replace={"modelDescription.xml": xml.replace('fmiVersion="2.0"',
                                                                             'fmiVersion="1.0"').encode()})


FMU_CASES = [
    ("not-a-zip", lambda src, d: (d / "x.fmu").write_text("just text") and d / "x.fmu", ["not a valid FMU"]),
    ("truncated-zip", lambda src, d: (d / "x.fmu").write_bytes(src.read_bytes()[: 50000]) and d / "x.fmu",
     ["not a valid FMU"]),
    ("bad-crc", lambda src, d: _corrupt_crc(src, d / "x.fmu"), ["corrupt FMU archive"]),
    ("zip-slip", lambda src, d: _copy_zip(src, d / "x.fmu", extra={"../../etc/evil": "x"}),
     ["unsafe zip member '../../etc/evil'"]),
    ("absolute-member", lambda src, d: _copy_zip(src, d / "x.fmu", extra={"/tmp/evil": "x"}),
     ["unsafe zip member"]),
    ("other-platform-only", lambda src, d: _copy_zip(
        src, d / "x.fmu", rename=lambda n: n.replace("linux64/Mass_Damper.so", "win64/Mass_Damper.dll")),
     ["no binary for this platform (linux64)", "win64"]),
    ("no-model-description", lambda src, d: _copy_zip(src, d / "x.fmu", drop={"modelDescription.xml"}),
     ["no modelDescription.xml"]),
    ("bad-xml", lambda src, d: _copy_zip(src, d / "x.fmu", replace={"modelDescription.xml": b"<fmiModel"}),
     ["invalid modelDescription.xml"]),
    ("fmi-1.0", lambda src, d: _fmi1(src, d / "x.fmu"), ["FMI 1.0 is not supported (", "FMI 2.0 or 3.0"]),
]


@pytest.mark.parametrize("case", FMU_CASES, ids=[c[0] for c in FMU_CASES])
def test_malformed_fmu(md_folder, tmp_path, capsys, case):
    name, make, fragments = case
    fmu = make(md_folder / "Mass_Damper.fmu", tmp_path)
    study = tmp_path / "s.toml"
    study.write_text(GOOD.replace('"Mass_Damper.fmu"', f'"{fmu.name}"'))
    code, _, err = run_cli(["validate", study], capsys)
    assert_one_line_error(code, err, ["[model] fmu", "x.fmu"] + fragments)
    if name != "other-platform-only":  # inspect needs no binary for this machine
        code, _, err = run_cli(["inspect", fmu], capsys)
        assert_one_line_error(code, err, fragments)


PROBE = '''
from pythonfmu import Fmi2Slave, Fmi2Causality, Fmi2Variability, Real, Integer, String, Boolean


class CliProbe(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.n = 1
        self.mode = 1
        self.k1 = 1.0
        self.label = "a"
        self.flag = False
        self.x = 0.0
        self.register_variable(Integer("n", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))
        self.register_variable(Integer("mode", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.fixed))
        self.register_variable(Real("k1", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))
        self.register_variable(String("label", causality=Fmi2Causality.parameter,
                                      variability=Fmi2Variability.fixed))
        self.register_variable(Boolean("flag", causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.fixed))
        self.register_variable(Real("x", causality=Fmi2Causality.output))

    def do_step(self, t, dt):
        self.x += dt * self.n * self.k1
        return True
'''

PROBE_STUDY = '''
[model]
fmu = "CliProbe.fmu"
stop = 1.0
output_interval = 0.1
{model}
[parameters]
{parameters}
[uncertain.u]
{uncertain}
[outputs]
variables = ["x"]
[method]
name = "montecarlo"
'''

K1 = 'variable = "k1"\ndistribution = "uniform"\nlower = 1.0\nupper = 2.0'

# (id, [model] lines, [parameters] lines, [uncertain.u] lines, fragments)
PROBE_CASES = [
    ("integer-continuous", "", "", 'variable = "n"\ndistribution = "uniform"\nlower = 1.0\nupper = 2.0',
     ["[uncertain.u]", "'n' has type Integer", "Real"]),
    ("no-me-interface", 'fmi_type = "ModelExchange"', "", K1,
     ["[model] fmi_type", "no ModelExchange interface", "valid: CoSimulation"]),
    ("integer-needs-integer", "", "n = 1.5", K1, ["[parameters] 'n'", "Integer: use an integer", "1.5"]),
    ("integer-as-string", "", 'n = "1"', K1, ["[parameters] 'n'", "Integer: use an integer", "'1'"]),
    ("integer-as-bool", "", "n = true", K1, ["[parameters] 'n'", "Integer: use an integer", "True"]),
    ("integer-beyond-int32", "", "n = 2147483648", K1,
     ["[parameters] 'n'", "does not fit 'n' (Integer, FMI 2.0)", "[-2147483648, 2147483647]"]),
    ("integer-below-int32", "", "n = -2147483649", K1, ["[parameters] 'n'", "does not fit"]),
    ("enumeration-not-an-item", "", "mode = 3", K1,
     ["[parameters] 'mode'", "3 is not an item of 'mode''s enumeration", "valid: 1, 2"]),
    ("enumeration-beyond-int32", "", "mode = 4294967296", K1, ["[parameters] 'mode'", "does not fit"]),
    ("enumeration-as-string", "", 'mode = "b"', K1, ["[parameters] 'mode'", "Enumeration: use an integer"]),
    ("string-with-nul", "", 'label = "a\\u0000b"', K1, ["[parameters] 'label'", "NUL character"]),
    ("string-as-number", "", "label = 5", K1, ["[parameters] 'label'", "String: use a quoted string"]),
    ("boolean-as-string", "", 'flag = "no"', K1, ["[parameters] 'flag'", "Boolean: use true or false", "'no'"]),
    ("boolean-as-int", "", "flag = 0", K1, ["[parameters] 'flag'", "Boolean: use true or false"]),
    ("real-case-only", "", "K1 = 1.0", K1, ["[parameters] 'K1'", "closest: 'k1'"]),
    ("uncertain-case-only", "", "", K1.replace('"k1"', '"K1"'), ["[uncertain.u]", "closest: 'k1'"]),
    ("uncertain-on-string", "", "", K1.replace('"k1"', '"label"'), ["[uncertain.u]", "'label' has type String"]),
]


ENUM_TYPE = ('<TypeDefinitions><SimpleType name="Mode"><Enumeration><Item name="a" value="1"/>'
             '<Item name="b" value="2"/></Enumeration></SimpleType></TypeDefinitions>')


def _with_enumeration(fmu: Path) -> None:
    """Declare `mode` an Enumeration with items 1 and 2 (pythonfmu cannot); the binary is unchanged."""
    import re
    with zipfile.ZipFile(fmu) as archive:
        xml = archive.read("modelDescription.xml").decode()
    xml = re.sub(r'(<ScalarVariable[^>]*name="mode"[^>]*>\s*)<Integer([^/]*)/>', r'\1<Enumeration '
                 r'declaredType="Mode"\2/>', xml)
    xml = xml.replace("<ModelVariables>", ENUM_TYPE + "<ModelVariables>", 1) if "<TypeDefinitions>" not in xml \
        else xml
    assert 'declaredType="Mode"' in xml
    tmp = fmu.with_suffix(".tmp")
    _copy_zip(fmu, tmp, replace={"modelDescription.xml": xml.encode()})
    tmp.replace(fmu)


@pytest.fixture(scope="module")
def probe_folder(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("probe")
    script = folder / "CliProbe.py"
    script.write_text(PROBE)
    _with_enumeration(build_pythonfmu(script, folder))
    return folder


@pytest.mark.parametrize("case", PROBE_CASES, ids=[c[0] for c in PROBE_CASES])
def test_malformed_for_fmu_types(probe_folder, capsys, case):
    name, model, parameters, uncertain, fragments = case
    path = probe_folder / f"{name}.toml"
    path.write_text(PROBE_STUDY.format(model=model, parameters=parameters, uncertain=uncertain))
    code, _, err = run_cli(["validate", path], capsys)
    assert_one_line_error(code, err, fragments)


def test_fmu_typed_values_that_are_valid(probe_folder):
    """The same variables with valid values are read back exactly (nothing coerced on the way)."""
    from fmuq.study import load_study
    path = probe_folder / "valid.toml"
    path.write_text(PROBE_STUDY.format(model="", parameters='n = 2147483647\nmode = 2\nlabel = "b c"\nflag = true',
                                       uncertain=K1))
    study = load_study(path)
    assert study.parameters == {"n": 2147483647, "mode": 2, "label": "b c", "flag": True}
    assert [type(v) for v in study.parameters.values()] == [int, int, str, bool]
    assert study.fmu.variables["mode"].items == (1, 2)


def test_accepted_values_mean_what_they_say(md_folder):
    """What is accepted is taken literally: an integer where a float belongs is that float, points = 7 is
    7 nodes, nominal = false is no nominal run, a dotted key is the dotted FMU name."""
    from fmuq.methods import get_method
    from fmuq.study import load_study
    text = (GOOD.replace('"damper.d" = 12.0', "damper.d = 12").replace("lower = 80.0", "lower = 80")
            .replace(MC, 'name = "collocation"\norder = 1\npoints = 7\nnominal = false\nrule = "random"'))
    path = md_folder / "literal.toml"
    path.write_text(text)
    study = load_study(path)
    assert study.parameters == {"damper.d": 12.0} and isinstance(study.parameters["damper.d"], float)
    assert study.uncertain[0].distribution.params == {"lower": 80.0, "upper": 120.0}
    plan = get_method("collocation").design(study)
    assert plan.runs == 7 and plan.info["nominal_run"] == -1 and plan.info["points"] == 7


def test_console_subprocess_has_no_traceback(md_folder):
    """The real process on a coercion case: exit status 2, one line, no traceback."""
    path = md_folder / "sub-points.toml"
    path.write_text(GOOD.replace(MC, 'name = "collocation"\npoints = 7.5'))
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.run([sys.executable, "-m", "fmuq.cli", "validate", str(path)], capture_output=True,
                          text=True, env=env, cwd=md_folder)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr
    assert proc.stderr.startswith("fmuq: error: ") and "[method] points" in proc.stderr and "7.5" in proc.stderr
