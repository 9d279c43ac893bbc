"""FMPy's two model-exchange solvers with lean callbacks: CVode (FMPy's SUNDIALS build and settings)
and FMPy's forward Euler.

fmpy.sundials.CVodeSolver is built per simulate_fmu call and reaches the FMU through FMPy's wrapper
methods from every right-hand-side evaluation. LeanCVode makes the same SUNDIALS calls with the same
settings (BDF, dense Newton, relative tolerance rtol, absolute tolerance rtol x the state nominals, max
step (stop - start) / 50, 500 steps per output, root finding on the event indicators) and the same FMU
calls in the same order inside the callbacks, but is created once per driver: start() re-initialises
it exactly as a new solver would begin (CVodeReInit + the tolerances of this run's nominals). The FMU
functions are looked up through `fmu_calls`, which the driver rebinds when the instance changes.
"""

from __future__ import annotations

from ctypes import CFUNCTYPE, byref, c_double, c_int, c_void_p, cast

import numpy as np

_RHS = CFUNCTYPE(c_int, c_double, c_void_p, c_void_p, c_void_p)  # CVRhsFn with plain addresses
_ROOT = CFUNCTYPE(c_int, c_double, c_void_p, c_void_p, c_void_p)  # CVRootFn


class SolverCallError(Exception):
    """An FMU call inside a solver callback failed (re-raised from step())."""


class LeanCVode:
    def __init__(self, nx: int, nz: int, fmu_calls, rtol: float, start: float, max_step: float,
                 max_steps: int = 500):
        from fmpy import sundials as sd

        self.sd = sd
        self._bound: list = []
        self.rebind(fmu_calls)  # set_time, set_x, get_x, get_dx, get_z, get_nominals, apply_inputs
        self.discrete = nx == 0
        self.nx = 1 if self.discrete else nx
        self.nz = nz
        self.rtol = rtol
        self.error_info = None
        self.failure: BaseException | None = None
        self.ctx = sd.SUNContext()
        self._ok(sd.SUNContext_Create(sd.SUN_COMM_NULL, byref(self.ctx)))
        self.x = sd.N_VNew_Serial(self.nx, self.ctx)
        self.abstol = sd.N_VNew_Serial(self.nx, self.ctx)
        self.px = sd.NV_DATA_S(self.x)
        self.pabstol = sd.NV_DATA_S(self.abstol)
        self.x_np = np.ctypeslib.as_array(self.px, (self.nx,))
        self.abstol_np = np.ctypeslib.as_array(self.pabstol, (self.nx,))
        self.ax = self.x_np.ctypes.data
        self.aabstol = self.abstol_np.ctypes.data
        self._fill_start()
        self.mem = sd.CVodeCreate(sd.CV_BDF, self.ctx)
        self._data: dict[int, int] = {}  # N_Vector address -> its data (CVode's vectors live as long as it)
        get_pointer = sd.nvector_serial.sundials_nvecserial["N_VGetArrayPointer_Serial"]
        get_pointer.argtypes, get_pointer.restype = [c_void_p], c_void_p
        self._array_pointer = get_pointer
        self._rhs = _RHS(self._right_hand_side())
        self._root = _ROOT(self._g)
        self._eh = sd.SUNErrHandlerFn(self._ehfun)
        lib = sd.cvode.sundials_cvode
        init = lib["CVodeInit"]
        init.argtypes, init.restype = [c_void_p, c_void_p, c_double, c_void_p], c_int
        root_init = lib["CVodeRootInit"]
        root_init.argtypes, root_init.restype = [c_void_p, c_int, c_void_p], c_int
        self._ok(init(self.mem, cast(self._rhs, c_void_p).value, start, self.x))
        self._ok(sd.CVodeSVtolerances(self.mem, rtol, self.abstol))
        self._ok(root_init(self.mem, nz, cast(self._root, c_void_p).value))
        self.A = sd.SUNDenseMatrix(self.nx, self.nx, self.ctx)
        self.LS = sd.SUNLinSol_Dense(self.x, self.A, self.ctx)
        self._ok(sd.CVodeSetLinearSolver(self.mem, self.LS, self.A))
        self._ok(sd.CVodeSetMaxStep(self.mem, max_step))
        self._ok(sd.CVodeSetMaxNumSteps(self.mem, max_steps))
        self._ok(sd.CVodeSetNoInactiveRootWarn(self.mem))
        self._ok(sd.SUNContext_PushErrHandler(self.ctx, self._eh, None))
        self._cvode = sd.CVode
        self._tret = sd.realtype(0.0)
        self._tret_ref = byref(self._tret)
        self._started = True

    def _ok(self, status: int) -> None:
        if status != 0:
            raise Exception("Call to CVode failed.")

    def _fill_start(self) -> None:
        """x and the absolute tolerances of a solver built now (FMPy's CVodeSolver.__init__)."""
        if self.discrete:
            self.x_np[:] = 1.0
            self.abstol_np[:] = 1.0
        else:
            self.f.get_x(self.ax, self.nx)
            self.f.get_nominals(self.aabstol, self.nx)
        self.abstol_np *= self.rtol

    def start(self, t0: float) -> None:
        """Begin a new run at t0 as a new CVodeSolver would (the first run uses the constructor's)."""
        self.failure = None
        if self._started:
            self._started = False
            return
        self._fill_start()
        self._ok(self.sd.CVodeReInit(self.mem, t0, self.x))
        self._ok(self.sd.CVodeSVtolerances(self.mem, self.rtol, self.abstol))

    def _ehfun(self, line, func, file, msg, err_code, err_user_data, sunctx) -> None:
        self.error_info = (err_code, func.decode("utf-8"), file.decode("utf-8"), msg.decode("utf-8"))

    def _address(self, vector: int) -> int:
        data = self._data.get(vector)
        if data is None:
            data = self._data[vector] = self._array_pointer(vector)
        return data

    def rebind(self, fmu_calls) -> None:
        """Use the FMU functions of a (new) instance; the callbacks call them without wrappers."""
        self.f = fmu_calls
        self.c = fmu_calls.c
        self._set_time, self._set_x, self._get_dx = fmu_calls._set_time, fmu_calls._set_x, fmu_calls._get_dx
        self._bound[:] = [self.c, self._set_time, self._set_x, self._get_dx]

    def _fail(self, function, status: int) -> int:
        from .calls import check

        try:
            check(function.__name__, status)
        except Exception as exc:  # noqa: BLE001 - handed back to step(); CVode stops
            self.failure = exc
        return -1

    def _right_hand_side(self):
        """FMPy's right-hand side (setTime, setContinuousStates(y), getDerivatives(ydot)) as a closure:
        the hottest code of a model-exchange run (hundreds of calls per run), every name a local; the
        instance's functions are read from self._bound, which rebind() refills."""
        bound, data, address_of, fail, nx = self._bound, self._data, self._address, self._fail, self.nx

        def f(t, y, ydot, user_data) -> int:
            c, set_time, set_x, get_dx = bound
            status = set_time(c, t)
            if status > 1:
                return fail(set_time, status)
            status = set_x(c, data.get(y) or address_of(y), nx)
            if status > 1:
                return fail(set_x, status)
            status = get_dx(c, data.get(ydot) or address_of(ydot), nx)
            if status > 1:
                return fail(get_dx, status)
            return 0

        def discrete(t, y, ydot, user_data) -> int:
            c, set_time, _, _ = bound
            status = set_time(c, t)
            if status > 1:
                return fail(set_time, status)
            (c_double * nx).from_address(address_of(ydot))[0] = 0.0  # the dummy state
            return 0

        return discrete if self.discrete else f

    def _g(self, t, y, gout, user_data) -> int:
        """FMPy's root function: setTime, all inputs at t, setContinuousStates(y), getEventIndicators."""
        f = self.f
        try:
            f.set_time(t)
            f.apply_inputs(t)
            if not self.discrete:
                f.set_x(self._address(y), self.nx)
            f.get_z(gout, self.nz)
        except BaseException as exc:  # noqa: BLE001
            self.failure = exc
            return -1
        return 0

    def step(self, t: float, t_next: float):
        if not self.discrete:
            self.f.get_x(self.ax, self.nx)
        tret = self._tret
        flag = self._cvode(self.mem, t_next, self.x, self._tret_ref, 1)  # CV_NORMAL
        if self.failure is not None:
            raise self.failure
        if not self.discrete:
            self.f.set_x(self.ax, self.nx)
        if flag < 0:
            raise RuntimeError("CVode error (code %s) in module %s, function %s: %s" % self.error_info)
        return flag > 0, None, tret.value  # FMPy reads the root info, but nothing uses it

    def reset(self, time: float) -> None:
        """After an event, as FMPy's CVodeSolver.reset (which refreshes the nominals but does not hand
        them to CVode: the run keeps its starting absolute tolerances)."""
        if not self.discrete:
            self.f.get_x(self.ax, self.nx)
            self.f.get_nominals(self.aabstol, self.nx)
            self.abstol_np *= self.rtol
        self.sd.CVodeReInit(self.mem, time, self.x)

    def close(self) -> None:
        sd = self.sd
        if self.mem:
            sd.CVodeFree(byref(c_void_p(self.mem)))
            self.mem = None


class LeanEuler:
    """FMPy's ForwardEuler: one explicit step per communication interval, roots from sign changes."""

    def __init__(self, nx: int, nz: int, fmu_calls):
        self.f = fmu_calls
        self.x, self.dx = np.zeros(nx), np.zeros(nx)
        self.z, self.prez = np.zeros(nz), np.zeros(nz)
        self.nx, self.nz = nx, nz

    def start(self, t0: float) -> None:
        self.f.get_z(self.z.ctypes.data, self.nz)  # FMPy builds its Euler after initialisation

    def step(self, t: float, t_next: float):
        f = self.f
        f.get_x(self.x.ctypes.data, self.nx)
        f.get_dx(self.dx.ctypes.data, self.nx)
        dt = t_next - t
        self.x += dt * self.dx
        f.set_x(self.x.ctypes.data, self.nx)
        self.prez[:] = self.z
        f.get_z(self.z.ctypes.data, self.nz)
        roots = np.zeros_like(self.z, dtype=np.int32)
        roots[(self.prez < 0) & (self.z >= 0)] = -1
        roots[(self.prez > 0) & (self.z <= 0)] = 1
        return bool(np.any(roots != 0)), roots, t_next

    def reset(self, time: float) -> None:
        pass

    def close(self) -> None:
        pass
