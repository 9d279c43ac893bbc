"""The default linkage's per-time responses, computed once when the FMU is built and shipped inside it.

A run of the model computes, at every communication time, the prescribed motion and the linear outputs'
responses to its five load cases (WheelLoader._entry: a Newton solve and an LU of the 27 x 27 Jacobian),
and the cycle's inverse kinematics before that (Cycle.build). They depend on the parameters of
LoaderParameters.response_key only, so for the FMU's start values they are the same in every run and every
process: `python -m fmus.build` computes them along a run from 0 to 100 s on the 0.02 s grid (the default
experiment), then the times in between along a 0.01 s run (fmuq's preflight checks the numerics at half
the communication step), and stores them among the FMU's resources as one .npy file per array in the folder
`loader_responses` (16 MB, uncompressed in the FMU). The FMU memory-maps them at instantiation (np.load
mmap_mode="r": no read, no copy; the worker processes of one machine share the pages of the one extraction),
makes the entries of the 0.02 s grid's times at once (a process's first run then costs what the next ones
do: made per time during it, their Python objects also made the garbage collector's full passes slow it by
~0.05 s) and those of the other times when a run first reaches them. A run on these grids then
solves nothing; stored bit for bit (float64),
the 0.02 s grid's outputs are those of the in-process model run along it from 0 (the 0.01 s points agree
with a run along the 0.01 s grid to Newton's tolerance, not bit for bit: another path to them). Any other
time or parameter set is computed as before.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .cycle import Cycle
from .model import WheelLoader, _Entry
from .parameters import LoaderParameters
from .variables import KINEMATIC

FILE = "loader_responses"   # a folder of <array name>.npy
GRID_STEPS = (0.02, 0.01)   # s: the FMU's default experiment, then the half step of fmuq's numerics check
GRID_STOP = 100.0


def precompute(params: LoaderParameters | None = None, stop: float = GRID_STOP,
               steps: tuple[float, ...] = GRID_STEPS) -> dict[str, np.ndarray]:
    """The cycle and the per-time entries of runs from 0 to `stop` at each of `steps` in turn, sharing what an
    earlier run computed (the order the runs visit them)."""
    params = params or LoaderParameters()
    model = WheelLoader(params, kinematics={})
    for step in steps:
        model.simulate(stop, step)
    keys = list(model.kinematics)
    entries = [model.kinematics[k] for k in keys]
    arrays = {f"cycle_{k}": v for k, v in model.cycle.arrays().items()}
    return {"key": np.array(params.response_key()), "times": np.array(keys, dtype=float),
            "q": np.array([e.q for e in entries]), "qd": np.array([e.qd for e in entries]),
            "qdd": np.array([e.qdd for e in entries]), "kinematic_names": np.array(KINEMATIC),
            "kinematic": np.array([e.kinematic for e in entries]),
            "response": np.array([e.response for e in entries]), **arrays}


def write(folder: Path, params: LoaderParameters | None = None) -> Path:
    """Store precompute() in folder/FILE/<name>.npy."""
    path = Path(folder) / FILE
    path.mkdir(parents=True, exist_ok=True)
    for name, array in precompute(params).items():
        np.save(path / f"{name}.npy", array, allow_pickle=False)
    return path


class ResponseTable:
    """The stored entries as WheelLoader.kinematics expects them (get / setitem by the time key): made from the
    arrays (views of their rows) at once for the default experiment's grid, on first use for the other
    stored times; entries computed later for other times are kept too."""

    def __init__(self, data: dict[str, np.ndarray]) -> None:
        names = tuple(str(n) for n in data["kinematic_names"])
        if names != KINEMATIC:
            raise ValueError(f"stored kinematic outputs {names} are not {KINEMATIC}: rebuild the FMU")
        if data["response"].ndim != 2:   # (times, 5 per linear output): _Entry.response's flat layout
            raise ValueError("stored responses are not in the flat per-output layout: rebuild the FMU")
        self._times, self._q, self._qd, self._qdd = data["times"], data["q"], data["qd"], data["qdd"]
        self._kinematic, self._response = data["kinematic"], data["response"]
        self._index = {t: i for i, t in enumerate(data["times"].tolist())}
        self._made: dict[float, _Entry] = {}
        self._make(_on_grid(data["times"], GRID_STEPS[0]))

    def _make(self, rows: np.ndarray) -> None:
        """The entries of `rows` now, each array's rows converted in one tolist() (about half the time of one
        per entry). load() makes the default experiment's: a first run then only reads them, and a worker
        process (fmuq's) makes them while it loads the FMU, before its runs."""
        times, kinematic, response = (a[rows].tolist() for a in (self._times, self._kinematic, self._response))
        for i, t, kin, resp in zip(rows.tolist(), times, kinematic, response):
            self._made[t] = _Entry(self._q[i], self._qd[i], self._qdd[i], kin, resp)

    def __len__(self) -> int:
        return len(self._index.keys() | self._made.keys())

    def get(self, key: float, default=None):
        entry = self._made.get(key)
        if entry is None:
            i = self._index.get(key)
            if i is None:
                return default
            entry = _Entry(self._q[i], self._qd[i], self._qdd[i], self._kinematic[i].tolist(),
                           self._response[i].tolist())
            self._made[key] = entry
        return entry

    def __setitem__(self, key: float, entry: _Entry) -> None:
        self._made[key] = entry


def _on_grid(times: np.ndarray, step: float) -> np.ndarray:
    """The rows whose time is a multiple of `step` (to the nanosecond of the keys)."""
    return np.flatnonzero(np.abs(np.round(times / step) * step - times) < 1e-9)


@dataclass
class Precomputed:
    key: tuple[float, ...]      # LoaderParameters.response_key() the table belongs to
    cycle: Cycle
    responses: ResponseTable


def load(path: Path) -> Precomputed:
    """The table in folder `path`, memory-mapped (read-only plain ndarray views of the mapped files)."""
    data = {f.stem: np.asarray(np.load(f, mmap_mode="r", allow_pickle=False)) for f in sorted(Path(path).glob("*.npy"))}
    cycle = Cycle.from_arrays({k[len("cycle_"):]: v for k, v in data.items() if k.startswith("cycle_")})
    return Precomputed(tuple(data["key"].tolist()), cycle, ResponseTable(data))
