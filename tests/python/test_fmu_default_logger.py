"""FMU tests with fmpy's default callbacks only (one logger style per process: fmpy's global
logger proxy crashes a process that mixes styles; the custom-logger tests run in their own
pytest process, see test_fmu_custom_logger.py)."""
import pathlib
import shutil
import threading
import time

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from helpers import (
    E_NAMES,
    F_NAMES,
    LAMBDA,
    MU,
    P_NAMES,
    RVE_F,
    RVE_NETWORK,
    RVE_PARAMS,
    SAMPLE_F,
    SIGMA_NAMES,
    new_slave,
    set_parameters,
    slave,
    vrs,
)


def case(model):
    """A deformation and a communication step size for a model: the RVE steps 1 s (one internal
    step of RVE_PARAMS), the neo-Hookean model 0.1 s."""
    return (RVE_F, 1.0) if model == "rve" else (SAMPLE_F, 0.1)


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
def test_simulate_with_an_input_ramp_gives_ordered_finite_stresses(fmu_path, model):
    if model == "rve":
        _simulate_rve_ramp(fmu_path)
        return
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


def _simulate_rve_ramp(fmu_path):
    # F33 ramped 1 -> 1.04 over 4 s, five 1 s steps (one internal step each) of the small RVE
    signal = np.array([(0.0, 1.0), (4.0, 1.04)], dtype=[("time", np.float64), ("F[3,3]", np.float64)])
    result = simulate_fmu(
        fmu_path,
        fmi_type="CoSimulation",
        start_values=dict(RVE_PARAMS),
        input=signal,
        stop_time=5.0,
        output_interval=1.0,
        output=["P[3,3]", "P[1,1]", "sigma[3,3]", "strain_energy_density", "newton_iterations", "drag.steps"],
    )
    p33 = result["P[3,3]"]
    for name in result.dtype.names:
        assert np.all(np.isfinite(result[name])), name
    assert len(p33) == 6
    # reference state, then a step at F = I (the input is held from the left end of each step)
    assert p33[0] == 0.0 and abs(p33[1]) < 1e-9
    # F33 = 1.01, 1.02, 1.03, 1.04 over the next steps: tension, growing with the stretch
    assert np.all(p33[2:] > 0), p33
    assert np.all(np.diff(p33[1:]) > 0), p33
    assert np.all(np.diff(result["strain_energy_density"][1:]) > 0)
    assert np.all(result["newton_iterations"][2:] > 0)
    # the drag counter counts the internal steps begun by the viscous background
    assert list(result["drag.steps"]) == [0, 1, 2, 3, 4, 5]


@pytest.mark.rve_switch
def test_state_rollback_is_bit_for_bit(model_description, unzipdir, vr, model):
    f0, h = case(model)
    fmu = slave(model_description, unzipdir, vr, "rollback", model=model)
    fv, pv = vrs(vr, F_NAMES), vrs(vr, P_NAMES + SIGMA_NAMES + ["strain_energy_density"])
    iv = vrs(vr, ["newton_iterations", "internal_steps", "drag.steps", "drag.evaluations"])
    fmu.setReal(fv, list(f0.ravel()))
    fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=h)
    state = fmu.getFMUstate()

    def run(fmu=fmu):
        out, counts = [], []
        for k in range(3):
            fmu.setReal(fv, list((f0 * (1 + 0.01 * k)).ravel()))
            fmu.doStep(currentCommunicationPoint=h + h * k, communicationStepSize=h)
            out.append(fmu.getReal(pv))
            counts.append(fmu.getInteger(iv))
        assert np.all(np.isfinite(out))
        return np.array(out), counts

    first, first_counts = run()
    fmu.setFMUstate(state)
    second, second_counts = run()
    assert np.array_equal(first.view(np.uint64), second.view(np.uint64))
    assert first_counts == second_counts
    if model == "rve":
        assert first[-1][P_NAMES.index("P[3,3]")] > 0
        # drag.steps (internal steps begun, retries after a cut included) counts on from the state
        assert np.all(np.diff([c[2] for c in first_counts]) >= 1) and first_counts[0][2] >= 2
    # serialised round trip
    fmu.setFMUstate(state)
    data = fmu.serializeFMUstate(state)
    restored = fmu.deSerializeFMUstate(data)
    fmu.setFMUstate(restored)
    third, third_counts = run()
    assert np.array_equal(third.view(np.uint64), first.view(np.uint64))
    assert third_counts == first_counts
    # a serialised state restores into another instance of the same FMU
    other = slave(model_description, unzipdir, vr, "rollback-other", model=model)
    imported = other.deSerializeFMUstate(data)
    other.setFMUstate(imported)
    fourth, _ = run(other)
    assert np.array_equal(fourth.view(np.uint64), first.view(np.uint64))
    other.freeFMUstate(imported)
    other.terminate()
    other.freeInstance()
    print(f"\n[{model}] serialised FMU state: {len(data)} bytes")
    # garbage is rejected
    with pytest.raises(FMICallException):
        fmu.deSerializeFMUstate(b"\x00" * len(data))
    fmu.freeFMUstate(restored)
    fmu.freeFMUstate(state)
    fmu.terminate()
    fmu.freeInstance()


def _fd_tangent(fmu, state, inputs, base, outputs, t, h, eps, columns=None):
    """Central rollback finite differences of the step map: columns d(outputs)/d(inputs[k]) for
    k in `columns` (default: all)."""
    cols = []
    for k in range(len(base)) if columns is None else columns:
        vals = []
        for sign in (1, -1):
            fmu.setFMUstate(state)
            x = list(base)
            x[k] += sign * eps
            fmu.setReal(inputs, x)
            fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
            vals.append(np.array(fmu.getReal(outputs)))
        cols.append((vals[0] - vals[1]) / (2 * eps))
    return np.array(cols).T


def _dominant_relative_error(a, fd):
    """max |a - fd| / |a| over the entries with |a| >= 10 % of max |a|, and max |a - fd| / max |a|."""
    scale = np.max(np.abs(a))
    dominant = np.abs(a) >= 0.1 * scale
    return np.max(np.abs(a - fd)[dominant] / np.abs(a)[dominant]), np.max(np.abs(a - fd)) / scale


@pytest.mark.rve_switch
@pytest.mark.parametrize("internal_steps", [1, 2, 4])
def test_directional_derivative_matches_rollback_finite_differences(model_description, unzipdir, vr, model, internal_steps):
    f1, h = case(model)
    if model != "rve" and internal_steps > 1:
        pytest.skip("the neo-Hookean model has no internal steps")
    # 2 internal steps: the FMU's default internal_time_step (0.5 s) under 1 s communication steps
    extra = {"internal_time_step": h / internal_steps} if model == "rve" else {}
    fmu = slave(model_description, unzipdir, vr, "tangent", model=model, **extra)
    fv, pv, sv = vrs(vr, F_NAMES), vrs(vr, P_NAMES), vrs(vr, SIGMA_NAMES)
    t = 0.0
    if model == "rve":
        # from a deformed, relaxing state: the tangent of the step with the history fixed
        f0 = np.eye(3)
        f0[2, 2] = 1.01
        fmu.setReal(fv, list(f0.ravel()))
        fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=h)
        t = h
    state = fmu.getFMUstate()
    base = list(f1.ravel())
    eps = 1e-5 if model == "rve" else 1e-6
    fd = _fd_tangent(fmu, state, fv, base, pv + sv, t, h, eps)
    fd_p, fd_s = fd[:9], fd[9:]
    fmu.setFMUstate(state)
    fmu.setReal(fv, base)
    fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
    # the reported tangent is the derivative of the whole communication step (its internal steps
    # chained), which the finite differences measure
    assert fmu.getInteger(vrs(vr, ["internal_steps", "step_cuts"])) == [internal_steps if model == "rve" else 1, 0]
    a_p = np.array([fmu.getDirectionalDerivative(pv, [fv[k]], [1.0]) for k in range(9)]).T
    a_s = np.array([fmu.getDirectionalDerivative(sv, [fv[k]], [1.0]) for k in range(9)]).T
    # a seed vector is the sum of its columns
    combo = np.array(fmu.getDirectionalDerivative(pv, [fv[0], fv[8]], [0.5, -2.0]))
    assert np.allclose(combo, 0.5 * a_p[:, 0] - 2.0 * a_p[:, 8], rtol=1e-12, atol=1e-12 * np.max(np.abs(a_p)))
    if model == "rve":
        err_p, err_p_all = _dominant_relative_error(a_p, fd_p)
        err_s, err_s_all = _dominant_relative_error(a_s, fd_s)
        print(
            f"\n[rve, {internal_steps} internal steps] dP/dF max |A| = {np.max(np.abs(a_p)):.4g} Pa; relative error vs rollback FD (eps {eps}): "
            f"dominant entries P {err_p:.2e}, sigma {err_s:.2e}; all entries / max|A|: P {err_p_all:.2e}, sigma {err_s_all:.2e}"
        )
        assert err_p < 1e-3 and err_s < 1e-3
        assert err_p_all < 1e-3 and err_s_all < 1e-3
        assert a_p[8, 8] > 0  # dP33/dF33: stiffening in tension
    else:
        assert np.max(np.abs(a_p - fd_p)) < 1e-6 * MU
        assert np.max(np.abs(a_s - fd_s)) < 1e-6 * MU
        # hyperelastic: dP/dF has major symmetry
        assert np.max(np.abs(a_p - a_p.T)) < 1e-9 * MU
    fmu.freeFMUstate(state)
    fmu.terminate()
    fmu.freeInstance()


def test_directional_derivative_in_initialization_mode(model_description, unzipdir, vr):
    # Hosts may ask for the initial tangent before the first step (FMI 2.0 allows it in
    # initialization mode): neo-Hookean at F = I, A = lambda I(x)I + 2 mu sym.
    fmu = new_slave(model_description, unzipdir, "init-tangent")
    fmu.instantiate()
    set_parameters(fmu, vr, {"model": "neo-hookean", "neo_hookean.mu": MU, "neo_hookean.lambda": LAMBDA})
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    pv, fv = vrs(vr, P_NAMES), vrs(vr, F_NAMES)
    d11 = np.array(fmu.getDirectionalDerivative(pv, [fv[0]], [1.0])).reshape(3, 3)
    d12 = np.array(fmu.getDirectionalDerivative(pv, [fv[1]], [1.0])).reshape(3, 3)
    fmu.exitInitializationMode()
    assert np.allclose(d11, np.diag([LAMBDA + 2 * MU, LAMBDA, LAMBDA]), rtol=1e-12, atol=1e-12 * MU)
    expected12 = np.zeros((3, 3))
    expected12[0, 1] = expected12[1, 0] = MU
    assert np.allclose(d12, expected12, rtol=1e-12, atol=1e-12 * MU)
    assert np.allclose(np.array(fmu.getDirectionalDerivative(pv, [fv[0]], [1.0])).reshape(3, 3), d11, rtol=0, atol=0)
    fmu.terminate()
    fmu.freeInstance()


@pytest.mark.rve_switch
def test_strain_input_directional_derivative(model_description, unzipdir, vr, model):
    _, h = case(model)
    fmu = slave(model_description, unzipdir, vr, "strain", strain=True, model=model)
    ev, pv = vrs(vr, E_NAMES), vrs(vr, P_NAMES)
    e = np.array([[0.05, 0.01, -0.02], [0.01, -0.03, 0.015], [-0.02, 0.015, 0.08]])
    eps, t = 1e-6, 0.0
    if model == "rve":
        # percent strains, reached in two steps so that the checked step is not cut
        e, eps, t = 0.1 * e, 1e-5, h
        fmu.setReal(ev, list((0.5 * e).ravel()))
        fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=h)
    state = fmu.getFMUstate()
    for (i, j) in [(0, 0), (0, 1), (1, 2), (2, 2)]:
        seed = [ev[3 * i + j]] if i == j else [ev[3 * i + j], ev[3 * j + i]]
        fmu.setFMUstate(state)
        fmu.setReal(ev, list(e.ravel()))
        fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
        if model == "rve":
            assert fmu.getInteger(vrs(vr, ["internal_steps", "step_cuts"])) == [1, 0]
        dp = np.array(fmu.getDirectionalDerivative(pv, seed, [1.0] * len(seed)))
        fd = []
        for sign in (1, -1):
            fmu.setFMUstate(state)
            x = e.copy()
            x[i, j] += sign * eps
            if i != j:
                x[j, i] += sign * eps
            fmu.setReal(ev, list(x.ravel()))
            fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
            fd.append(np.array(fmu.getReal(pv)))
        fd = (fd[0] - fd[1]) / (2 * eps)
        if model == "rve":
            assert np.max(np.abs(dp - fd)) < 1e-3 * np.max(np.abs(dp)), (i, j, dp, fd)
        else:
            assert np.max(np.abs(dp - fd)) < 1e-6 * MU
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


@pytest.mark.rve_switch
@pytest.mark.parametrize(
    "name,value",
    [("F[2,2]", float("nan")), ("F[1,1]", -1.0), ("F[1,1]", 0.0), ("F[3,3]", float("inf"))],
)
def test_invalid_inputs_return_error_and_the_instance_frees_cleanly(model_description, unzipdir, vr, name, value, model):
    f0, h = case(model)
    fmu = slave(model_description, unzipdir, vr, "invalid", model=model)
    fv = vrs(vr, F_NAMES)
    fmu.setReal(fv, list(f0.ravel()))
    fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=h)
    good = fmu.getFMUstate()
    p_good = fmu.getReal(vrs(vr, P_NAMES))
    fmu.setReal([vr[name]], [value])
    with pytest.raises(FMICallException) as e:
        fmu.doStep(currentCommunicationPoint=h, communicationStepSize=h)
    assert e.value.status == 3
    # the model never saw the input: the outputs are those of the last good step
    assert fmu.getReal(vrs(vr, P_NAMES)) == p_good
    # documented recovery: restore the last good state and go on
    fmu.setFMUstate(good)
    fmu.doStep(currentCommunicationPoint=h, communicationStepSize=h)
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


# --- the RVE only: scenes and pre-generated networks ---------------------------------------------


@pytest.mark.parametrize("scene", ["shear", "quasi_static", "scenes/relaxation.toml"])
def test_the_scene_parameter_accepts_presets_and_paths(model_description, unzipdir, vr, scene):
    fmu = slave(model_description, unzipdir, vr, "scene", model="rve", scene=scene)
    fmu.setReal(vrs(vr, F_NAMES), list(RVE_F.ravel()))
    fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=1.0)
    p = fmu.getReal(vrs(vr, P_NAMES))
    assert all(np.isfinite(p)) and p[8] > 0
    drag_steps, drag_evaluations = fmu.getInteger(vrs(vr, ["drag.steps", "drag.evaluations"]))
    if scene == "quasi_static":
        # no [effects.drag] in the scene: the drag counters read 0
        assert (drag_steps, drag_evaluations) == (0, 0)
    else:
        # FMU parameters override the scene's solver settings: one internal step of 1 s per
        # 1 s communication step (relaxation.toml has time_step = 0.5, which would give 2);
        # drag.steps counts the internal steps begun, including the halves after a step cut
        internal_steps, step_cuts = fmu.getInteger(vrs(vr, ["internal_steps", "step_cuts"]))
        assert internal_steps == 1
        assert drag_steps >= internal_steps + step_cuts and drag_evaluations > drag_steps
    fmu.terminate()
    fmu.freeInstance()


def test_the_shipped_network_gives_the_same_result_as_generating(model_description, unzipdir, vr, tmp_path):
    shipped = pathlib.Path(unzipdir, "resources", "networks", RVE_NETWORK)
    assert shipped.is_file(), "homeostat pack ships the small test network"
    # the same FMU without its pre-generated networks: the instance generates the network
    bare = tmp_path / "bare"
    shutil.copytree(unzipdir, bare)
    shutil.rmtree(bare / "resources" / "networks")
    outputs = vrs(vr, P_NAMES + SIGMA_NAMES + ["strain_energy_density"])
    results, seconds = [], []
    for d in (unzipdir, str(bare)):
        start = time.perf_counter()
        fmu = slave(model_description, d, vr, "shipped", model="rve")
        seconds.append(time.perf_counter() - start)
        fmu.setReal(vrs(vr, F_NAMES), list(RVE_F.ravel()))
        fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=1.0)
        results.append(np.array(fmu.getReal(outputs)))
        fmu.terminate()
        fmu.freeInstance()
    assert results[0][8] > 0
    assert np.array_equal(results[0].view(np.uint64), results[1].view(np.uint64))
    print(f"\n[rve] instantiate+initialise 40 um: shipped network {seconds[0]:.3f} s, generated {seconds[1]:.3f} s")


# --- the RVE with cells -------------------------------------------------------------------------

# One cell near the face x = 0 of the small test RVE (its adhesions reach across that face), a
# dozen focal adhesions of six clusters: cheap, and every part of the cells' step map is there.
SMALL_CELLS_SCENE = """
description = "test: one cell in the 40 um test RVE"
[rve]
edge_length = 40.0
concentration = 1.5
seed = 1
[effects.drag]
viscosity = 6.9e-4
[effects.cells]
positions = [[4.0, 20.0, 20.0]]
max_focal_adhesions = 12
clusters_per_adhesion = 6
binding_rate = 0.3
stress_fiber_stiffness = 50.0
contraction_speed = 0.2
"""


def test_with_cells_rollback_is_bit_for_bit_and_the_tangent_is_the_derivative_of_the_step(model_description, unzipdir, vr, tmp_path):
    """From the reference state, a 1 s communication step of four internal steps in which focal
    adhesions form (at the starts of the later internal steps, from states that depend on F):
    Get/Set and Serialize/DeSerialize FMU state replay the step bit for bit, bonds included; and
    the directional derivatives are the derivative of the step map with its bond set, measured by
    rollback finite differences."""
    scene = tmp_path / "cells.toml"
    scene.write_text(SMALL_CELLS_SCENE)
    fmu = slave(model_description, unzipdir, vr, "cells", model="rve", scene=str(scene), internal_time_step=0.25)
    fv, pv = vrs(vr, F_NAMES), vrs(vr, P_NAMES)
    counts = vrs(vr, ["cells.count", "cells.focal_adhesions", "cells.clusters", "cells.integrins", "cells.adhesions_formed"])
    forces = vrs(vr, ["cells.tension", "cells.integrin_force_mean", "cells.integrin_force_max"])
    f = np.eye(3)
    f[2, 2] = 1.002
    base = list(f.ravel())
    state = fmu.getFMUstate()
    blob = fmu.serializeFMUstate(state)

    def step(x):
        fmu.setReal(fv, x)
        fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=1.0)
        return np.array(fmu.getReal(pv + forces)), fmu.getInteger(counts)

    first = step(base)
    assert first[1][0] == 1 and first[1][4] > 0 and first[0][9] > 0, first
    assert fmu.getInteger(vrs(vr, ["internal_steps"])) == [4]
    a = np.array([fmu.getDirectionalDerivative(pv, [fv[k]], [1.0]) for k in range(9)]).T
    fmu.setFMUstate(state)
    again = step(base)
    restored = fmu.deSerializeFMUstate(blob)
    fmu.setFMUstate(restored)
    decoded = step(base)
    for other in (again, decoded):
        assert np.array_equal(other[0].view(np.uint64), first[0].view(np.uint64)) and other[1] == first[1]
    eps = 1e-5
    cols = [0, 4, 8, 1]
    fd = _fd_tangent(fmu, state, fv, base, pv, 0.0, 1.0, eps, columns=cols)
    err = np.max(np.abs(a[:, cols] - fd)) / np.max(np.abs(a))
    print(f"\n[rve + cells] {first[1][4]} adhesions formed inside the step; dP/dF vs rollback FD: {err:.2e} of max |A| = {np.max(np.abs(a)):.3g} Pa")
    assert err < 1e-4
    fmu.freeFMUstate(state)
    fmu.freeFMUstate(restored)
    fmu.terminate()
    fmu.freeInstance()


def test_an_incomplete_step_is_discarded_at_the_last_converged_time(model_description, unzipdir, vr, tmp_path):
    """fmi2Discard provoked: with `solver.min_step_fraction = 1` the RVE does not cut a failing
    internal step, so a 2 % strain step Newton cannot finish in 6 iterations returns fmi2Discard
    at once; fmi2LastSuccessfulTime is the end of the last converged internal step, the outputs are
    finite, and the instance goes on from there. The same step with the default (cuts down to
    1e-6 of the step) completes: the key is what makes the difference."""
    fv, pv = vrs(vr, F_NAMES), vrs(vr, P_NAMES)
    f = np.eye(3)
    f[2, 2] = 1.02
    text = "[effects.drag]\nviscosity = 6.9e-4\n[solver]\nmax_iterations = 6\n"
    for name, extra in [("no_cuts", "min_step_fraction = 1.0\n"), ("default", "")]:
        scene = tmp_path / f"{name}.toml"
        scene.write_text(text + extra)
        fmu = slave(model_description, unzipdir, vr, name, model="rve", scene=str(scene), internal_time_step=0.5)
        fmu.setReal(fv, list(f.ravel()))
        status = 0  # fmi2OK
        try:
            fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=1.0)
        except FMICallException as e:
            status = e.status
        last = fmu.getRealStatus(2)  # fmi2LastSuccessfulTime
        p = fmu.getReal(pv)
        assert all(np.isfinite(p)), (name, p)
        if name == "no_cuts":
            assert status == 2, status  # fmi2Discard
            assert last == 0.0
            # the host's own cut: back to F = I from the last successful time converges at once
            fmu.setReal(fv, list(np.eye(3).ravel()))
            fmu.doStep(currentCommunicationPoint=last, communicationStepSize=0.5)
            assert fmu.getRealStatus(2) == 0.5
        else:
            assert status == 0, status
            assert last == 1.0 and fmu.getInteger(vrs(vr, ["step_cuts"]))[0] > 0
        fmu.terminate()
        fmu.freeInstance()
