"""The FMI calls of the lean drivers, resolved once per instance from the library FMPy loaded.

FMPy's wrapper methods (fmu.doStep, fmu.getReal) build ctypes arrays and look up the function by
name on every call, which costs more than a small model's step. The drivers call the same C
functions through prototypes of their own (`dll[name]` gives a new function object, so FMPy's own
argtypes stay untouched), with value references and value buffers allocated once, and check the
status exactly as FMPy does (above Warning raises FMICallException). Everything rare (initialisation,
event iteration, terminate, reset) still goes through FMPy's methods.
"""

from __future__ import annotations

from ctypes import c_bool, c_double, c_int, c_size_t, c_void_p
from dataclasses import dataclass

import numpy as np
from fmpy.fmi1 import FMICallException

_ONE = c_size_t(1)  # a count argument of the raw functions (never changed)
WARNING = 1  # FMPy raises for any status above fmi2Warning / fmi3Warning

#: FMI 2.0 and 3.0 value types: name -> (numpy dtype of the C type, the Get/Set suffix)
_FMI2_TYPES = {"Real": (np.float64, "Real"), "Integer": (np.int32, "Integer"), "Enumeration": (np.int32, "Integer"),
               "Boolean": (np.int32, "Boolean")}
_FMI3_TYPES = {"Float64": (np.float64, "Float64"), "Float32": (np.float32, "Float32"), "Int8": (np.int8, "Int8"),
               "UInt8": (np.uint8, "UInt8"), "Int16": (np.int16, "Int16"), "UInt16": (np.uint16, "UInt16"),
               "Int32": (np.int32, "Int32"), "UInt32": (np.uint32, "UInt32"), "Int64": (np.int64, "Int64"),
               "UInt64": (np.uint64, "UInt64"), "Enumeration": (np.int64, "Int64"), "Boolean": (np.bool_, "Boolean")}
#: the order in which FMPy's Recorder reads the types (kept, so that a driver makes the same calls)
_RECORD_ORDER = {"2": ["Real", "Integer", "Boolean"],
                 "3": ["Float32", "Float64", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64",
                       "UInt64", "Boolean"]}


def fmi3(description) -> bool:
    return description.fmiVersion.startswith("3")


def value_type(description, variable) -> tuple[type, str]:
    """(numpy dtype, Get/Set suffix) of a variable, Enumeration mapped as FMPy does."""
    table = _FMI3_TYPES if fmi3(description) else _FMI2_TYPES
    if variable.type not in table:
        raise ValueError(f"variable {variable.name!r} has type {variable.type}, which fmuq cannot record or set")
    return table[variable.type]


def check(name: str, status: int) -> None:
    """FMPy's rule: a status above Warning is an error of that call."""
    if status > WARNING:
        raise FMICallException(function=name, status=status)


class Calls:
    """Raw FMI functions of one loaded library (rebuilt when the library is loaded again)."""

    def __init__(self, fmu, description):
        self.fmu = fmu
        self.v3 = fmi3(description)
        self.prefix = "fmi3" if self.v3 else "fmi2"
        self.component = fmu.component
        self.component_arg = c_void_p(fmu.component)  # for the raw functions

    def raw(self, name: str):
        """A fresh function `prefix + name` without argtypes: every argument must be a prebuilt ctypes
        object of the C parameter's exact type (module docstring)."""
        f = self.fmu.dll[self.prefix + name]
        f.argtypes, f.restype = None, c_int
        return f

    def function(self, name: str, *argtypes, restype=c_int):
        """A fresh prototype of `prefix + name` from the FMU's library."""
        f = self.fmu.dll[self.prefix + name]
        f.argtypes, f.restype = argtypes, restype
        return f

    def accessor(self, verb: str, suffix: str):
        """fmi2GetReal-like (c, vr*, n, values*) or fmi3GetFloat64-like (c, vr*, n, values*, n_values)."""
        if self.v3:
            return self.function(verb + suffix, c_void_p, c_void_p, c_size_t, c_void_p, c_size_t)
        return self.function(verb + suffix, c_void_p, c_void_p, c_size_t, c_void_p)


class Lifecycle:
    """The calls a run makes once each (reset, experiment set-up, initialisation, terminate): FMPy's
    methods' C calls with FMPy's arguments, as prebuilt ctypes objects (FMPy's wrapper converts them and
    looks the function up on every call, ~2 us each)."""

    def __init__(self, calls: Calls):
        self.component = calls.component_arg
        self.prefix, self.v3 = calls.prefix, calls.v3
        self.functions = {name: calls.raw(name) for name in
                          ("Reset", "EnterInitializationMode", "ExitInitializationMode", "Terminate")}
        if not self.v3:
            self.functions["SetupExperiment"] = calls.raw("SetupExperiment")
        self._experiments: dict[tuple, tuple] = {}

    def __call__(self, name: str) -> None:
        """fmi2<name>(c) / fmi3<name>(c): Reset, ExitInitializationMode, Terminate (and FMI 2's
        EnterInitializationMode)."""
        status = self.functions[name](self.component)
        if status > WARNING:
            check(self.prefix + name, status)

    def experiment(self, tolerance: float | None, start: float, stop: float | None) -> None:
        """fmi2SetupExperiment / fmi3EnterInitializationMode (toleranceDefined, tolerance, startTime,
        stopTimeDefined, stopTime), the arguments made as FMPy's setupExperiment and
        enterInitializationMode make them."""
        key = (tolerance, start, stop)
        args = self._experiments.get(key)
        if args is None:
            boolean = c_bool if self.v3 else c_int
            args = (self.component, boolean(tolerance is not None), c_double(0.0 if tolerance is None else tolerance),
                    c_double(start), boolean(stop is not None), c_double(0.0 if stop is None else stop))
            self._experiments[key] = args
        name = "EnterInitializationMode" if self.v3 else "SetupExperiment"
        status = self.functions[name](*args)
        if status > WARNING:
            check(self.prefix + name, status)


@dataclass
class _Group:
    """Variables of one C type read or written in one call, into a preallocated numpy buffer."""

    names: list[str]
    dtype: type
    suffix: str
    vrs: np.ndarray


def _groups(description, names: list[str], order: list[str] | None = None) -> list[_Group]:
    """Variables grouped by C type, in modelDescription order within a group (as FMPy groups them)."""
    wanted = set(names)
    groups: dict[str, _Group] = {}
    for v in description.modelVariables:
        if v.name in wanted and v.name != "time":
            dtype, suffix = value_type(description, v)
            group = groups.setdefault(suffix, _Group([], dtype, suffix, np.zeros(0, np.uint32)))
            group.names.append(v.name)
            group.vrs = np.append(group.vrs, np.uint32(v.valueReference))
    keys = order if order is not None else list(groups)
    return [groups[k] for k in keys if k in groups]


class Samples:
    """Output rows recorded at the communication points, straight from the FMU into numpy arrays.

    One getter call per C type and row (FMPy's Recorder makes the same calls, in the same order);
    the buffers grow if a run has more points than planned (events).
    """

    def __init__(self, description, names: list[str], rows: int):
        self.v3 = fmi3(description)
        self.groups = _groups(description, names, _RECORD_ORDER["3" if self.v3 else "2"])
        self.names = names
        self.rows = max(2, rows)
        self.times = np.empty(self.rows)
        self.data = [np.empty((self.rows, len(g.names)), g.dtype) for g in self.groups]
        self.count = 0
        self.getters: list = []

    def bind(self, calls: Calls) -> None:
        self.component = calls.component_arg
        self.getters = [(calls.raw("Get" + g.suffix), c_void_p(g.vrs.ctypes.data), c_size_t(len(g.vrs)))
                        for g in self.groups]
        self._addresses()

    def _addresses(self) -> None:
        """(raw getter, vr address, count, one address per row) per group, all ctypes objects made here:
        no per-sample conversion. Rebuilt with the buffers (they hold the memory the addresses point into)."""
        self.plan = [(getter, vrs, n, [c_void_p(a) for a in range(data.ctypes.data, data.ctypes.data
                                                                   + self.rows * data.strides[0], data.strides[0])])
                     for (getter, vrs, n), data in zip(self.getters, self.data)]

    def clear(self) -> None:
        self.count = 0

    def sample(self, time: float) -> None:
        k = self.count
        if k == self.rows:
            self._grow()
        self.times[k] = time
        c = self.component
        for getter, vrs, n, rows in self.plan:
            status = getter(c, vrs, n, rows[k], n) if self.v3 else getter(c, vrs, n, rows[k])
            if status > WARNING:
                check(getter.__name__, status)
        self.count = k + 1

    def _grow(self) -> None:
        self.rows *= 2
        self.times = np.resize(self.times, self.rows)
        self.data = [np.resize(d, (self.rows, d.shape[1])) for d in self.data]
        if self.getters:
            self._addresses()

    def columns(self) -> dict[str, np.ndarray]:
        """Recorded values per name as float64 (a view for float64 types)."""
        out = {}
        for group, data in zip(self.groups, self.data):
            for j, name in enumerate(group.names):
                out[name] = np.asarray(data[:self.count, j], dtype=np.float64)
        return {name: out[name] for name in self.names}


class Setter:
    """Writes the values of one group of variables from a numpy buffer (inputs, start values)."""

    def __init__(self, calls: Calls, group: _Group):
        self.function = calls.accessor("Set", group.suffix)
        self.name = f"{calls.prefix}Set{group.suffix}"
        self.component = calls.component
        self.vrs = group.vrs
        self.n = len(group.vrs)
        self.v3 = calls.v3

    def __call__(self, values: np.ndarray) -> None:
        address = values.ctypes.data
        if self.v3:
            status = self.function(self.component, self.vrs.ctypes.data, self.n, address, self.n)
        else:
            status = self.function(self.component, self.vrs.ctypes.data, self.n, address)
        if status > WARNING:
            check(self.name, status)


class StartValues:
    """The node's values, set as FMPy's apply_start_values sets them (one variable per call, in
    modelDescription order; before initialisation what is settable then, the rest in initialisation
    mode; anything left is an error), with the variables looked up once per set of names and numbers
    set through the raw setters (FMPy's setReal wrapper costs ten times the call)."""

    def __init__(self, description):
        self.description = description
        self.variables = {v.name: v for v in description.modelVariables}
        self.order = {v.name: i for i, v in enumerate(description.modelVariables)}
        self._plans: dict[tuple[str, ...], tuple[list, list, list[str]]] = {}
        self._setters: dict[str, tuple] = {}
        self._kinds: dict[str, tuple[type, str]] = {}

    def bind(self, calls: Calls) -> None:
        self.calls = calls
        self._setters = {}

    def plan(self, names) -> tuple[list, list, list[str]]:
        given = tuple(names)  # the runs of a study name the same variables in the same order
        if given in self._plans:
            return self._plans[given]
        key = tuple(sorted(names, key=lambda n: self.order.get(n, -1)))
        if key not in self._plans:
            from fmpy.simulation import settable_in_initialization_mode, settable_in_instantiated

            before, during, left = [], [], []
            for name in key:
                v = self.variables.get(name)
                if v is not None and settable_in_instantiated(v):
                    before.append(v)
                elif v is not None and settable_in_initialization_mode(v):
                    during.append(v)
                else:
                    left.append(name)
            self._plans[key] = (before, during, left)
        self._plans[given] = self._plans[key]
        return self._plans[key]

    def _setter(self, v):
        """(raw setter, vr buffer, value buffer, their addresses, name) for v's type, made once per type
        (the buffers live in the tuple with the c_void_p addresses that point into them)."""
        if v.name not in self._kinds:
            self._kinds[v.name] = value_type(self.description, v)
        dtype, suffix = self._kinds[v.name]
        if suffix not in self._setters:
            vr, buffer = np.zeros(1, np.uint32), np.zeros(1, dtype)
            self._setters[suffix] = (self.calls.raw("Set" + suffix), vr, buffer, c_void_p(vr.ctypes.data),
                                     c_void_p(buffer.ctypes.data), f"{self.calls.prefix}Set{suffix}")
        return self._setters[suffix]

    def apply(self, fmu, variables: list, values: dict) -> None:
        c, v3, one = self.calls.component_arg, self.calls.v3, _ONE
        for v in variables:
            value = values[v.name]
            if v.type == "Boolean" and isinstance(value, str):
                if value.lower() not in ("true", "false"):
                    raise Exception(f'The start value "{value}" for variable "{v.name}" could not be '
                                    "converted to Boolean")
                value = value.lower() == "true"
            if v.type == "String" or v.shape:
                getattr(fmu, "setString" if v.type == "String" else "set" + value_type(self.description, v)[1])(
                    [v.valueReference], [v._python_type(value)])
                continue
            setter, vr, buffer, vr_address, address, name = self._setter(v)
            vr[0] = v.valueReference
            buffer[0] = v._python_type(value)
            status = setter(c, vr_address, one, address, one) if v3 else setter(c, vr_address, one, address)
            if status > WARNING:
                check(name, status)
