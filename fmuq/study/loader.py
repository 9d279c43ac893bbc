"""load_study: parse the TOML file and build a Study, checking every table before anything runs.

The per-table readers of [model], [parameters], [outputs], [method], [execution] and [results] live here;
[uncertain]/[inputs] are in quantities.py, typed value checks in reader.py, FMU checks in fmu_checks.py.
"""

from __future__ import annotations

import difflib
import importlib.util
import math
import tomllib
from pathlib import Path

from fmuq.fmu import FmuError, open_fmu
from fmuq.fmu.model import RECORDABLE_TYPES
from fmuq.study.correlated import read_correlation
from fmuq.study.digest import runs_digest, study_digest
from fmuq.study.fmu_checks import FmuChecks
from fmuq.study.quantities import distinct_names, no_duplicates, read_inputs, read_uncertain
from fmuq.study.reader import (DRIVERS, EXECUTION_KEYS, EXECUTORS, FMI_TYPES, MODEL_KEYS, OUTPUT_KEYS,
                               REPORT_KEYS,
                               RESULTS_KEYS, REUSE_MODES, SOLVERS, TOP_KEYS, Reader, flatten)
from fmuq.study.schema import (ExecutionSpec, MethodSpec, ModelSpec, ReportSpec, Study, StudyError,
                               available_cores)
from fmuq.study.system_model import check_system_values, is_system, read_system_model

MAX_TIMES = 50_000_000   # output grid points of one run (400 MB per output)
MAX_WORKERS = 4096


def load_study(path: Path | str, check_fmu: bool = True) -> Study:
    """Parse, validate and resolve a study file; raises StudyError (one line) on any problem."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise StudyError(f"{path}: study file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise StudyError(f"{path}: cannot read the study file: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"{path}: invalid TOML: {' '.join(str(exc).split())}") from None
    return _Loader(path, text, data, check_fmu).load()


class _Loader:
    def __init__(self, path: Path, text: str, data: dict, check_fmu: bool):
        self.path, self.text, self.data, self.check_fmu = path, text, data, check_fmu
        self.r = Reader(path)
        self.fmu = FmuChecks(self.r)

    def load(self) -> Study:
        d, r = self.data, self.r
        r.keys("", d, TOP_KEYS)
        for key in ("model", "outputs", "method"):
            if key not in d:
                raise r.fail("", f"missing table [{key}]")
        if "description" in d and not isinstance(d["description"], str):
            raise r.fail("description", f"must be a string, got {d['description']!r}")
        model = self.model(r.table("[model]", d["model"]))
        parameters = self.parameters(r.table("[parameters]", d.get("parameters", {})))
        inputs = read_inputs(r, self.fmu, r.table("[inputs]", d.get("inputs", {})), model)
        uncertain = read_uncertain(r, self.fmu, r.table("[uncertain]", d.get("uncertain", {})), model)
        if not uncertain:
            raise r.fail("[uncertain]", "the study has no uncertain quantity; add an [uncertain.<name>] table "
                                        "(a single deterministic run needs no UQ study: `fmpy simulate`)")
        no_duplicates(r, parameters, inputs, uncertain)
        correlation = read_correlation(r, r.table("[correlation]", d.get("correlation", {})), uncertain)
        if model.system is not None:
            settable = set(inputs) | {u.variable for u in uncertain}
            check_system_values(r, model.system, self.fmu.info, settable, parameters)
        outputs = self.outputs(r.table("[outputs]", d["outputs"]))
        distinct_names(r, uncertain, outputs)
        method = self.method(r.table("[method]", d["method"]), model, uncertain)
        execution = self.execution(r.table("[execution]", d.get("execution", {})))
        results_dir = self.results(r.table("[results]", d.get("results", {})))
        report = self.report(r.table("[report]", d.get("report", {})), outputs)
        digest = study_digest(self.data, model, self.fmu.info, r.files, method.name)
        runs = runs_digest(self.data, model, self.fmu.info, r.files)
        return Study(path=self.path, text=self.text, digest=digest, runs_digest=runs, model=model,
                     parameters=parameters, uncertain=uncertain, outputs=outputs, method=method,
                     execution=execution, results_dir=results_dir, inputs=inputs, fmu=self.fmu.info,
                     report=report, correlation=correlation)

    def model(self, t: dict) -> ModelSpec:
        r = self.r
        if is_system(t):
            model, _, self.fmu.info = read_system_model(r, t, self.check_fmu)
            return model
        r.keys("[model]", t, MODEL_KEYS)
        if "fmu" not in t:
            raise r.fail("[model]", "missing key 'fmu' (path of the .fmu file, relative to the study file; "
                                    "or [[model.components]] for a system of FMUs)")
        fmu = r.resolve(r.string("[model] fmu", t["fmu"]))
        default: dict = {}
        interfaces = list(FMI_TYPES)
        if self.check_fmu:
            try:
                self.fmu.info = open_fmu(fmu)
            except FmuError as exc:
                raise r.fail("[model] fmu", str(exc)) from None
            default, interfaces = self.fmu.info.default_experiment, self.fmu.info.interfaces
        start = r.number("[model] start", t.get("start", default.get("start") or 0.0))
        if "stop" in t or default.get("stop") is not None:
            stop = r.number("[model] stop", t.get("stop", default.get("stop")))
        else:
            raise r.fail("[model]", "missing key 'stop' (the FMU has no default stop time)")
        if not stop > start:
            raise r.fail("[model] stop", f"must be > start ({start:g}), got {stop:g}")
        fallback = default.get("step_size") or (stop - start) / 500
        interval = r.number("[model] output_interval", t.get("output_interval", fallback), positive=True)
        if interval > stop - start:
            raise r.fail("[model] output_interval", f"{interval:g} is longer than stop - start = {stop - start:g}")
        n_times = math.floor((stop - start) / interval + 1e-9) + 1  # as output_grid counts
        if n_times > MAX_TIMES:
            raise r.fail("[model] output_interval", f"{interval:g} s over [{start:g}, {stop:g}] s makes {n_times:.3g} "
                                                    f"output times ({n_times * 8 / 2**30:.3g} GiB per output and run); "
                                                    f"valid: at most {MAX_TIMES} times")
        fmi_type = r.string("[model] fmi_type", t.get("fmi_type", interfaces[0]), FMI_TYPES)
        if fmi_type not in interfaces:
            raise r.fail("[model] fmi_type", f"the FMU has no {fmi_type} interface; valid: {', '.join(interfaces)}")
        for key in ("solver", "step_size"):
            if key in t and fmi_type != "ModelExchange":
                raise r.fail(f"[model] {key}", "applies to fmi_type = \"ModelExchange\" only")
        solver = r.string("[model] solver", t.get("solver", "CVode"), SOLVERS)
        tolerance = r.number("[model] tolerance", t["tolerance"], positive=True) if "tolerance" in t else None
        if tolerance is not None and not tolerance < 1:
            raise r.fail("[model] tolerance", f"is a relative tolerance: valid: a number in (0, 1), got {tolerance:g}")
        step = r.number("[model] step_size", t["step_size"], positive=True) if "step_size" in t else None
        if solver == "Euler" and step is not None and not math.isclose(round(interval / step) * step, interval):
            raise r.fail("[model] step_size", f"output_interval {interval:g} must be a multiple of step_size {step:g}")
        communication = self.communication_step(t, fmi_type, interval, default.get("step_size"))
        return ModelSpec(fmu=fmu, start=start, stop=stop, output_interval=interval, fmi_type=fmi_type,
                         solver=solver, tolerance=tolerance, step_size=step, communication_step=communication)

    def communication_step(self, t: dict, fmi_type: str, interval: float, default: float | None) -> float | None:
        """The co-simulation doStep size: as given (it must divide the output interval), else the largest
        step <= the FMU's default-experiment stepSize that divides the output interval, else None (= the
        output interval, FMPy's choice)."""
        r = self.r
        if "communication_step" not in t:
            if fmi_type != "CoSimulation" or not default or default >= interval * (1 - 1e-9):
                return None
            return interval / math.ceil(interval / default - 1e-9)
        if fmi_type != "CoSimulation":
            raise r.fail("[model] communication_step", "applies to fmi_type = \"CoSimulation\" only (model "
                         "exchange: tolerance, or step_size with solver = \"Euler\")")
        step = r.number("[model] communication_step", t["communication_step"], positive=True)
        ratio = interval / step
        if ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-9 * ratio:
            raise r.fail("[model] communication_step", f"{step:g} must divide output_interval {interval:g} "
                         f"(e.g. {interval / max(1, math.ceil(ratio)):g})")
        return step

    def parameters(self, t: dict) -> dict:
        r, out = self.r, {}

        def twice(name: str) -> StudyError:
            return r.fail(f"[parameters] {name!r}", "is given twice (once as a quoted and once as a dotted key); "
                                                    "keep one")

        for name, value in flatten(t, lambda v: False, twice).items():
            where = f"[parameters] {name!r}"
            var = self.fmu.settable(where, name)
            out[name] = self.fmu.fixed_value(where, var, value)
        return out

    def outputs(self, t: dict) -> list[str]:
        r = self.r
        r.keys("[outputs]", t, OUTPUT_KEYS)
        names = t.get("variables")
        if not isinstance(names, list) or not names or not all(isinstance(n, str) and n for n in names):
            raise r.fail("[outputs] variables", f"must be a non-empty array of variable names, got {names!r}")
        if len(set(names)) != len(names):
            dup = next(n for n in names if names.count(n) > 1)
            raise r.fail("[outputs] variables", f"{dup!r} is listed twice")
        for name in names:
            var = self.fmu.variable(f"[outputs] variables {name!r}", name)
            if var is not None and (var.type not in RECORDABLE_TYPES or var.shape):
                raise r.fail(f"[outputs] variables {name!r}", f"has type {var.type}; outputs must be scalar "
                                                              "Real, Integer, Enumeration or Boolean")
        return list(names)

    def method(self, t: dict, model: ModelSpec, uncertain: list) -> MethodSpec:
        """The method and every option, design and analysis alike, checked now: not after the runs."""
        from fmuq.methods import METHOD_OPTIONS, MethodError, get_method
        r = self.r
        if "name" not in t:
            raise r.fail("[method]", f"missing key 'name'; valid: {', '.join(sorted(METHOD_OPTIONS))}")
        name = r.string("[method] name", t["name"], tuple(sorted(METHOD_OPTIONS)))
        options = {k: v for k, v in t.items() if k != "name"}
        r.keys(f"[method] ({name})", options, set(METHOD_OPTIONS[name]))
        dims = sum(len(u.germ_names) for u in uncertain)
        try:
            get_method(name).check_options(options, (model.start, model.stop), dims)
        except MethodError as exc:
            raise r.fail(f"[method] {exc.key}" if exc.key else "[method]", exc.detail) from None
        return MethodSpec(name=name, options=options)

    def execution(self, t: dict) -> ExecutionSpec:
        r = self.r
        r.keys("[execution]", t, EXECUTION_KEYS)
        executor = r.string("[execution] executor", t.get("executor", "processes"), EXECUTORS)
        if executor == "dask" and importlib.util.find_spec("distributed") is None:
            raise r.fail("[execution] executor", "\"dask\" needs dask.distributed: pip install \"fmuq[dask]\"")
        workers = (r.integer("[execution] workers", t["workers"], 1, MAX_WORKERS) if "workers" in t
                   else available_cores())
        timeout = r.number("[execution] timeout", t["timeout"], positive=True) if "timeout" in t else None
        scheduler = None
        if "scheduler" in t:
            if executor != "dask":
                raise r.fail("[execution] scheduler", f"needs executor = \"dask\" (executor is {executor!r})")
            scheduler = r.string("[execution] scheduler", t["scheduler"])
        return ExecutionSpec(
            executor=executor, workers=workers, timeout=timeout,
            retries=r.integer("[execution] retries", t.get("retries", 0), 0, 100),
            recycle_after=(r.integer("[execution] recycle_after", t["recycle_after"], 1)
                           if "recycle_after" in t else None),
            scheduler=scheduler,
            block_size=(r.integer("[execution] block_size", t["block_size"], 1, 1_000_000)
                        if "block_size" in t else None),
            reuse=r.string("[execution] reuse", t.get("reuse", "reset"), REUSE_MODES),
            check_numerics=r.boolean("[execution] check_numerics", t.get("check_numerics", True)),
            driver=r.string("[execution] driver", t.get("driver", "lean"), DRIVERS))

    def results(self, t: dict) -> Path:
        """The results folder (writability is checked before running: resources.check_results_dir)."""
        self.r.keys("[results]", t, RESULTS_KEYS)
        if "dir" in t:
            folder = self.r.resolve(self.r.string("[results] dir", t["dir"]))
        else:
            folder = self.r.base / "results" / self.path.stem
        if folder.exists() and not folder.is_dir():
            raise self.r.fail("[results] dir", f"{str(folder)!r} is a file, not a folder; valid: a folder path")
        return folder

    def report(self, t: dict, outputs: list[str]) -> ReportSpec:
        """[report] limits = {output = value}, exceedance = [p, ...], confidence: checked against the outputs."""
        r = self.r
        r.keys("[report]", t, REPORT_KEYS)
        limits: dict[str, float] = {}
        for name, value in flatten(r.table("[report] limits", t.get("limits", {})), lambda v: False).items():
            where = f"[report] limits {name!r}"
            if name not in outputs:
                close = [o for o in outputs if o.casefold() == name.casefold()] or \
                    difflib.get_close_matches(name, outputs, n=1, cutoff=0.5)
                hint = f"did you mean {close[0]!r}? " if close else ""
                raise r.fail(where, f"not an output of this study; {hint}outputs: {', '.join(outputs)}")
            limits[name] = r.number(where, value)
        given = t.get("exceedance", [])
        if not isinstance(given, list):
            raise r.fail("[report] exceedance", f"must be an array of probabilities, got {given!r}")
        exceedance = []
        for k, p in enumerate(given):
            p = r.number(f"[report] exceedance[{k}]", p)
            if not 0 < p < 1:
                raise r.fail(f"[report] exceedance[{k}]", f"must be a probability in (0, 1), got {p:g}")
            exceedance.append(p)
        confidence = r.number("[report] confidence", t.get("confidence", 0.95))
        if not 0 < confidence < 1:
            raise r.fail("[report] confidence", f"must be in (0, 1), got {confidence:g}")
        return ReportSpec(limits=limits, exceedance=exceedance, confidence=confidence)
