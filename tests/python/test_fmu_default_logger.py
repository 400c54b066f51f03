"""FMU tests with fmpy's default callbacks only (one logger style per process: fmpy's global
logger proxy crashes a process that mixes styles; the custom-logger tests run in their own
pytest process, see test_fmu_custom_logger.py)."""
import threading

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from helpers import E_NAMES, F_NAMES, LAMBDA, MU, P_NAMES, SAMPLE_F, SIGMA_NAMES, slave, vrs


def test_validate_fmu_reports_no_problems(fmu_path):
    assert validate_fmu(fmu_path) == []


def test_model_description_declares_capabilities(model_description):
    cs = model_description.coSimulation
    assert cs.modelIdentifier == "homeostat"
    assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate and cs.providesDirectionalDerivative
    assert cs.canHandleVariableCommunicationStepSize
    assert cs.canNotUseMemoryManagementFunctions
    units = {u.name for u in model_description.unitDefinitions}
    assert {"Pa", "um", "s", "mg/ml", "pN"} <= units
    byname = {v.name: v for v in model_description.modelVariables}
    assert byname["P[1,2]"].unit == "Pa" and byname["P[1,2]"].causality == "output"
    assert byname["F[2,2]"].causality == "input" and float(byname["F[2,2]"].start) == 1.0
    assert byname["edge_length"].unit == "um"


@pytest.mark.rve_switch
def test_simulate_with_an_input_ramp_gives_ordered_finite_stresses(fmu_path):
    signal = np.array([(0.0, 1.0), (1.0, 1.2)], dtype=[("time", np.float64), ("F[1,1]", np.float64)])
    result = simulate_fmu(
        fmu_path,
        fmi_type="CoSimulation",
        start_values={"model": "neo-hookean", "neo_hookean.mu": MU, "neo_hookean.lambda": LAMBDA},
        input=signal,
        stop_time=1.0,
        output_interval=0.1,
        output=["P[1,1]", "P[2,2]", "P[3,3]", "P[1,2]", "sigma[1,1]", "sigma[2,2]", "strain_energy_density"],
    )
    p11, p22, p33 = result["P[1,1]"], result["P[2,2]"], result["P[3,3]"]
    for name in result.dtype.names:
        assert np.all(np.isfinite(result[name])), name
    # the input is held over each step from its left end: the first step (from t = 0, F = I) is
    # stress-free, and the stress lags the ramp by one step
    assert p11[0] == 0.0 and p11[1] == 0.0
    # uniaxial stretch: tension grows along the stretch, lateral stress is smaller and equal
    assert np.all(np.diff(p11[1:]) > 0)
    assert np.all(p11[2:] > p22[2:]) and np.all(p22[2:] > 0)
    assert np.allclose(p22, p33, rtol=1e-12, atol=0)
    assert np.all(result["P[1,2]"] == 0)
    assert np.all(np.diff(result["strain_energy_density"][1:]) > 0)
    # inputs are applied at the left end of each step (held): the value at t = 1 is the stretch
    # fmpy interpolated at t = 0.9, i.e. 1.18
    lam = 1.18
    assert p11[-1] == pytest.approx(MU * (lam - 1 / lam) + LAMBDA * np.log(lam) / lam, rel=1e-9)
    assert result["sigma[1,1]"][-1] == pytest.approx(p11[-1], rel=1e-12)


@pytest.mark.rve_switch
def test_state_rollback_is_bit_for_bit(model_description, unzipdir, vr):
    fmu = slave(model_description, unzipdir, vr, "rollback")
    fv, pv = vrs(vr, F_NAMES), vrs(vr, P_NAMES + SIGMA_NAMES)
    fmu.setReal(fv, list(SAMPLE_F.ravel()))
    fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.1)
    state = fmu.getFMUstate()

    def run():
        out = []
        for k in range(3):
            fmu.setReal(fv, list((SAMPLE_F * (1 + 0.01 * k)).ravel()))
            fmu.doStep(currentCommunicationPoint=0.1 + 0.1 * k, communicationStepSize=0.1)
            out.append(fmu.getReal(pv))
        return np.array(out)

    first = run()
    fmu.setFMUstate(state)
    second = run()
    assert np.array_equal(first.view(np.uint64), second.view(np.uint64))
    # serialised round trip
    fmu.setFMUstate(state)
    data = fmu.serializeFMUstate(state)
    restored = fmu.deSerializeFMUstate(data)
    fmu.setFMUstate(restored)
    assert np.array_equal(run().view(np.uint64), first.view(np.uint64))
    # garbage is rejected
    with pytest.raises(FMICallException):
        fmu.deSerializeFMUstate(b"\x00" * len(data))
    fmu.freeFMUstate(restored)
    fmu.freeFMUstate(state)
    fmu.terminate()
    fmu.freeInstance()


def _fd_tangent(fmu, state, inputs, base, outputs, eps=1e-6):
    cols = []
    for k in range(len(base)):
        vals = []
        for sign in (1, -1):
            fmu.setFMUstate(state)
            x = list(base)
            x[k] += sign * eps
            fmu.setReal(inputs, x)
            fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.1)
            vals.append(np.array(fmu.getReal(outputs)))
        cols.append((vals[0] - vals[1]) / (2 * eps))
    return np.array(cols).T


@pytest.mark.rve_switch
def test_directional_derivative_matches_rollback_finite_differences(model_description, unzipdir, vr):
    fmu = slave(model_description, unzipdir, vr, "tangent")
    state = fmu.getFMUstate()
    fv, pv, sv = vrs(vr, F_NAMES), vrs(vr, P_NAMES), vrs(vr, SIGMA_NAMES)
    base = list(SAMPLE_F.ravel())
    fd_p = _fd_tangent(fmu, state, fv, base, pv)
    fd_s = _fd_tangent(fmu, state, fv, base, sv)
    fmu.setFMUstate(state)
    fmu.setReal(fv, base)
    fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.1)
    a_p = np.array([fmu.getDirectionalDerivative(pv, [fv[k]], [1.0]) for k in range(9)]).T
    a_s = np.array([fmu.getDirectionalDerivative(sv, [fv[k]], [1.0]) for k in range(9)]).T
    assert np.max(np.abs(a_p - fd_p)) < 1e-6 * MU
    assert np.max(np.abs(a_s - fd_s)) < 1e-6 * MU
    # hyperelastic: dP/dF has major symmetry
    assert np.max(np.abs(a_p - a_p.T)) < 1e-9 * MU
    fmu.freeFMUstate(state)
    fmu.terminate()
    fmu.freeInstance()


@pytest.mark.rve_switch
def test_strain_input_directional_derivative(model_description, unzipdir, vr):
    fmu = slave(model_description, unzipdir, vr, "strain", strain=True)
    state = fmu.getFMUstate()
    ev, pv = vrs(vr, E_NAMES), vrs(vr, P_NAMES)
    e = np.array([[0.05, 0.01, -0.02], [0.01, -0.03, 0.015], [-0.02, 0.015, 0.08]])
    for (i, j) in [(0, 0), (0, 1), (1, 2), (2, 2)]:
        seed = [ev[3 * i + j]] if i == j else [ev[3 * i + j], ev[3 * j + i]]
        fmu.setFMUstate(state)
        fmu.setReal(ev, list(e.ravel()))
        fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.1)
        dp = np.array(fmu.getDirectionalDerivative(pv, seed, [1.0] * len(seed)))
        fd = []
        for sign in (1, -1):
            fmu.setFMUstate(state)
            x = e.copy()
            x[i, j] += sign * 1e-6
            if i != j:
                x[j, i] += sign * 1e-6
            fmu.setReal(ev, list(x.ravel()))
            fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.1)
            fd.append(np.array(fmu.getReal(pv)))
        assert np.max(np.abs(dp - (fd[0] - fd[1]) / 2e-6)) < 1e-6 * MU
    fmu.freeFMUstate(state)
    fmu.terminate()
    fmu.freeInstance()


def test_two_instances_in_one_process_and_two_threads(model_description, unzipdir, vr):
    a = slave(model_description, unzipdir, vr, "a")
    b = slave(model_description, unzipdir, vr, "b")
    fv = vrs(vr, F_NAMES)
    a.setReal(fv, list(SAMPLE_F.ravel()))
    a.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.1)
    b.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.1)
    assert max(abs(x) for x in b.getReal(vrs(vr, P_NAMES))) == 0.0
    assert max(abs(x) for x in a.getReal(vrs(vr, P_NAMES))) > 1.0

    results = {}

    def run(fmu, key, stretch):
        out = []
        for k in range(100):
            fmu.setReal([vr["F[1,1]"]], [1.0 + stretch * k / 100])
            fmu.doStep(currentCommunicationPoint=0.1 + 0.01 * k, communicationStepSize=0.01)
            out.append(fmu.getReal([vr["P[1,1]"]])[0])
        results[key] = out

    sa, sb = a.getFMUstate(), b.getFMUstate()
    threads = [threading.Thread(target=run, args=(a, "a", 0.2)), threading.Thread(target=run, args=(b, "b", 0.3))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    parallel = dict(results)
    a.setFMUstate(sa)
    b.setFMUstate(sb)
    run(a, "a", 0.2)
    run(b, "b", 0.3)
    assert parallel == results
    for fmu, s in ((a, sa), (b, sb)):
        fmu.freeFMUstate(s)
        fmu.terminate()
    a.freeInstance()
    b.freeInstance()


def test_out_of_order_calls_return_error(model_description, unzipdir, vr):
    from fmpy.fmi2 import FMU2Slave

    fmu = FMU2Slave(
        guid=model_description.guid,
        unzipDirectory=unzipdir,
        modelIdentifier=model_description.coSimulation.modelIdentifier,
        instanceName="order",
    )
    fmu.instantiate()
    for call in (
        lambda: fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.1),
        lambda: fmu.exitInitializationMode(),
        lambda: fmu.terminate(),
        lambda: fmu.getReal([vr["P[1,1]"]]),
    ):
        with pytest.raises(FMICallException) as e:
            call()
        assert e.value.status == 3
    fmu.setString([vr["model"]], ["neo-hookean"])
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    with pytest.raises(FMICallException):
        fmu.setupExperiment(startTime=0.0)
    fmu.exitInitializationMode()
    with pytest.raises(FMICallException):
        fmu.setReal([vr["neo_hookean.mu"]], [1.0])
    with pytest.raises(FMICallException):
        fmu.doStep(currentCommunicationPoint=0.5, communicationStepSize=0.1)
    fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.1)
    fmu.terminate()
    fmu.freeInstance()


@pytest.mark.parametrize(
    "name,value",
    [("F[2,2]", float("nan")), ("F[1,1]", -1.0), ("F[1,1]", 0.0), ("F[3,3]", float("inf"))],
)
def test_invalid_inputs_return_error_and_the_instance_frees_cleanly(model_description, unzipdir, vr, name, value):
    fmu = slave(model_description, unzipdir, vr, "invalid")
    fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.1)
    good = fmu.getFMUstate()
    fmu.setReal([vr[name]], [value])
    with pytest.raises(FMICallException) as e:
        fmu.doStep(currentCommunicationPoint=0.1, communicationStepSize=0.1)
    assert e.value.status == 3
    # documented recovery: restore the last good state and go on
    fmu.setFMUstate(good)
    fmu.doStep(currentCommunicationPoint=0.1, communicationStepSize=0.1)
    assert all(np.isfinite(fmu.getReal(vrs(vr, P_NAMES))))
    fmu.freeFMUstate(good)
    fmu.terminate()
    fmu.freeInstance()


def test_strain_not_positive_definite_is_an_error(model_description, unzipdir, vr):
    fmu = slave(model_description, unzipdir, vr, "strain-invalid", strain=True)
    fmu.setReal([vr["E[1,1]"]], [-0.5])
    with pytest.raises(FMICallException):
        fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.1)
    fmu.freeInstance()
