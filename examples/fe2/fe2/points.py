"""Material points: one Homeostat FMU instance (fmpy FMU2Slave) per macroscopic quadrature point.

The FMI protocol of a material point in a macroscopic Newton method (docs/FMU.md):

    converged state   s_n = fmi2GetFMUstate                      (commit, once per macroscopic step)
    every iterate k:  fmi2SetFMUstate(s_n); fmi2SetReal(F_k); fmi2DoStep(t_n, h);
                      fmi2GetReal(P); fmi2GetDirectionalDerivative(P; F)   (9 seeds -> dP/dF)

so an iterate never pollutes the converged state of a history-dependent point, and a failed
point (fmi2Discard or fmi2Error: the FMU keeps its last good state) is simply restored for the
retried, smaller step. Variables are looked up by name in modelDescription.xml, never by value
reference.

Units: F is dimensionless, P and A = dP/dF are in Pa (the FMU's units), times in s.
"""
import time
from ctypes import byref, c_double, c_uint

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)
from fmpy.logging import addLoggerProxy

F_NAMES = [f"F[{i},{j}]" for i in range(1, 4) for j in range(1, 4)]
P_NAMES = [f"P[{i},{j}]" for i in range(1, 4) for j in range(1, 4)]

# fmpy keeps one global logger proxy per process: every instance of this process shares one
# callbacks struct (mixing a custom logger with fmpy's default callbacks crashes the process).
_MESSAGES = {}


def _logger(env, instance_name, status, category, message):
    _MESSAGES.setdefault(instance_name.decode(), []).append(message.decode(errors="replace"))


_CALLBACKS = None


def callbacks():
    """The process-wide FMI callbacks (custom logger collecting the FMU's messages per instance)."""
    global _CALLBACKS
    if _CALLBACKS is None:
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(_logger)
        # the FMU never calls the memory callbacks (canNotUseMemoryManagementFunctions)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE()
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE()
        addLoggerProxy(byref(cb))
        _CALLBACKS = cb
    return _CALLBACKS


def messages(instance_name):
    """The FMU's log messages for one instance since the last call (and clears them)."""
    return _MESSAGES.pop(instance_name, [])


class Stats:
    """Counters and wall times (s) of the FMI calls of one rank's material points."""

    KEYS = ("instantiate", "set_state", "set_real", "do_step", "get_real", "tangent", "get_state")

    def __init__(self):
        self.calls = 0  # fmi2DoStep calls (material-point evaluations)
        self.restores = 0  # fmi2SetFMUstate calls
        self.rollbacks = 0  # restores that discarded a computed iterate or a failed step
        self.failures = 0  # fmi2DoStep calls that returned Discard or Error
        self.time = dict.fromkeys(self.KEYS, 0.0)
        # process CPU time in fmi2DoStep (s): the model's own cost, less sensitive than wall
        # time to other processes sharing the cores (with one FMU thread per process)
        self.cpu_do_step = 0.0

    def as_dict(self):
        return {"calls": self.calls, "restores": self.restores, "rollbacks": self.rollbacks,
                "failures": self.failures, "cpu_do_step": self.cpu_do_step,
                **{f"t_{k}": v for k, v in self.time.items()}}


class PointFailure:
    """A material point that could not complete a step: global index, FMI status, FMU message."""

    def __init__(self, index, status, message):
        self.index, self.status, self.message = index, status, message

    def __repr__(self):
        label = {2: "discard", 3: "error", 4: "fatal"}.get(self.status, str(self.status))
        return f"point {self.index}: fmi2DoStep {label}: {self.message}"


class FmuPoints:
    """The FMU instances of the quadrature points `indices` (global point numbers) on this rank.

    `params` are FMU parameters by name (str -> String, bool -> Boolean, int -> Integer for
    Integer variables, else Real), typed from modelDescription.xml.
    """

    def __init__(self, fmu_path, indices, params, unzipdir=None):
        self.md = read_model_description(fmu_path)
        self.unzipdir = unzipdir or extract(fmu_path)
        self.var = {v.name: v for v in self.md.modelVariables}
        missing = [n for n in F_NAMES + P_NAMES + list(params) if n not in self.var]
        if missing:
            raise ValueError(f"{fmu_path}: no variables named {missing} in modelDescription.xml")
        self.vr_f = [self.var[n].valueReference for n in F_NAMES]
        self.vr_p = [self.var[n].valueReference for n in P_NAMES]
        # ctypes buffers for fmpy's bound FMI functions (fmi2SetReal, fmi2GetReal,
        # fmi2GetDirectionalDerivative): fmpy's convenience wrappers build these on every call
        self._c_vr_f = (c_uint * 9)(*self.vr_f)
        self._c_vr_p = (c_uint * 9)(*self.vr_p)
        self._c_known = [(c_uint * 1)(vr) for vr in self.vr_f]
        self._c_one = (c_double * 1)(1.0)
        self._c_in = (c_double * 9)()
        self._c_out = (c_double * 9)()
        self.indices = list(indices)
        self.stats = Stats()
        self.names = [f"qp{g}" for g in self.indices]
        self.slaves = []
        self.states = []
        self._dirty = []
        t0 = time.perf_counter()
        cb = callbacks()
        for name in self.names:
            s = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzipdir,
                          modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
            s.instantiate(callbacks=cb)
            # errors are always logged; a discard's reason (the RVE's Newton giving up) only in
            # its category, which a host that cuts steps wants to report
            s.setDebugLogging(True, ["logStatusDiscard"])
            self._set_parameters(s, params)
            s.setupExperiment(startTime=0.0)
            s.enterInitializationMode()
            try:
                s.exitInitializationMode()
            except FMICallException as e:
                raise RuntimeError(f"material point {name}: fmi2ExitInitializationMode failed: "
                                   + " / ".join(messages(name))) from e
            self.slaves.append(s)
            self.states.append(s.getFMUstate())
            self._dirty.append(False)
        self.stats.time["instantiate"] += time.perf_counter() - t0
        self.t = 0.0

    def _set_parameters(self, s, params):
        for name, value in params.items():
            v = self.var[name]
            vr = [v.valueReference]
            if v.type == "String":
                s.setString(vr, [str(value)])
            elif v.type == "Boolean":
                s.setBoolean(vr, [bool(value)])
            elif v.type == "Integer":
                s.setInteger(vr, [int(value)])
            else:
                s.setReal(vr, [float(value)])

    def _tangent(self, s):
        """A[i,J,k,L] = dP_iJ/dF_kL of the last step: one directional derivative per F entry."""
        a = np.empty((9, 9))
        out = self._c_out
        for col, known in enumerate(self._c_known):
            s.fmi2GetDirectionalDerivative(s.component, self._c_vr_p, 9, known, 1, self._c_one, out)
            a[:, col] = out
        return a.reshape(3, 3, 3, 3)

    def _set_f(self, s, F):
        self._c_in[:] = F.ravel().tolist()
        s.fmi2SetReal(s.component, self._c_vr_f, 9, self._c_in)

    def _get_p(self, s):
        s.fmi2GetReal(s.component, self._c_vr_p, 9, self._c_out)
        return np.reshape(self._c_out, (3, 3))

    def initial_tangent(self):
        """dP/dF of the reference state (before the first step), shape (n, 3, 3, 3, 3), Pa."""
        t0 = time.perf_counter()
        out = np.array([self._tangent(s) for s in self.slaves]).reshape(len(self.slaves), 3, 3, 3, 3)
        self.stats.time["tangent"] += time.perf_counter() - t0
        return out

    def evaluate(self, F, t, h):
        """Trial step of every local point from its converged state at time t over h with F held
        (shape (n, 3, 3)): returns P (n, 3, 3), A (n, 3, 3, 3, 3) and the list of PointFailure.
        Every point is evaluated even when one fails, so that the counters do not depend on how
        points are spread over ranks."""
        n = len(self.slaves)
        P = np.zeros((n, 3, 3))
        A = np.zeros((n, 3, 3, 3, 3))
        failures = []
        tm = self.stats.time
        for k, s in enumerate(self.slaves):
            t0 = time.perf_counter()
            s.setFMUstate(self.states[k])
            t1 = time.perf_counter()
            self.stats.restores += 1
            if self._dirty[k]:
                self.stats.rollbacks += 1
            self._set_f(s, F[k])
            t2 = time.perf_counter()
            c2 = time.process_time()
            self.stats.calls += 1
            self._dirty[k] = True
            try:
                # we restore earlier states: noSetFMUStatePriorToCurrentPoint = false
                s.doStep(currentCommunicationPoint=t, communicationStepSize=h,
                         noSetFMUStatePriorToCurrentPoint=False)
            except FMICallException as e:
                self.stats.cpu_do_step += time.process_time() - c2
                tm["set_state"] += t1 - t0
                tm["set_real"] += t2 - t1
                tm["do_step"] += time.perf_counter() - t2
                self.stats.failures += 1
                failures.append(PointFailure(self.indices[k], e.status, " / ".join(messages(self.names[k]))))
                continue
            t3 = time.perf_counter()
            self.stats.cpu_do_step += time.process_time() - c2
            P[k] = self._get_p(s)
            t4 = time.perf_counter()
            A[k] = self._tangent(s)
            t5 = time.perf_counter()
            tm["set_state"] += t1 - t0
            tm["set_real"] += t2 - t1
            tm["do_step"] += t3 - t2
            tm["get_real"] += t4 - t3
            tm["tangent"] += t5 - t4
        return P, A, failures

    def commit(self):
        """Takes the current states (the converged iterate of every point) as s_{n+1}."""
        t0 = time.perf_counter()
        for k, s in enumerate(self.slaves):
            new = s.getFMUstate()
            s.freeFMUstate(self.states[k])
            self.states[k] = new
            self._dirty[k] = False
        self.stats.time["get_state"] += time.perf_counter() - t0

    def close(self):
        for k, s in enumerate(self.slaves):
            s.freeFMUstate(self.states[k])
            try:
                s.terminate()
            except FMICallException:
                pass  # an instance left in the error state by a failed trial step
            s.freeInstance()
        self.slaves, self.states = [], []
