"""Helpers shared by the FMU tests."""
import numpy as np

MU = 800.0
LAMBDA = 1500.0
F_NAMES = [f"F[{i},{j}]" for i in range(1, 4) for j in range(1, 4)]
E_NAMES = [f"E[{i},{j}]" for i in range(1, 4) for j in range(1, 4)]
P_NAMES = [f"P[{i},{j}]" for i in range(1, 4) for j in range(1, 4)]
SIGMA_NAMES = [f"sigma[{i},{j}]" for i in range(1, 4) for j in range(1, 4)]
SAMPLE_F = np.array([[1.08, 0.04, -0.03], [0.02, 0.97, 0.05], [-0.01, 0.03, 1.12]])


# The small RVE of the tests: a 40 um cube of collagen at 1.5 mg/ml, seed 1 (about 300 nodes; the
# FMU ships it pre-generated in resources/networks/), in water (scene "default"), one internal
# time step per 1 s communication step. Each step takes a fraction of a second.
RVE_PARAMS = {"model": "rve", "edge_length": 40.0, "concentration": 1.5, "seed": 1, "internal_time_step": 1.0}
RVE_NETWORK = "cube_40um_1.5mgml_seed1.json"
# A moderate deformation for the RVE (its stress is of order 0.01-1 Pa at percent strains).
RVE_F = np.array([[1.0, 0.005, 0.01], [0.0, 1.0, 0.0], [0.0, 0.0, 1.02]])
MODELS = ["neo-hookean", "rve"]


def new_slave(model_description, unzipdir, name):
    from fmpy.fmi2 import FMU2Slave

    return FMU2Slave(
        guid=model_description.guid,
        unzipDirectory=unzipdir,
        modelIdentifier=model_description.coSimulation.modelIdentifier,
        instanceName=name,
    )


def set_parameters(fmu, vr, params):
    """Sets parameters by name, by the Python type of the value (str, bool, int, float)."""
    for name, value in params.items():
        if isinstance(value, str):
            fmu.setString([vr[name]], [value])
        elif isinstance(value, bool):
            fmu.setBoolean([vr[name]], [value])
        elif isinstance(value, int) and name in ("seed", "elements_per_fiber"):
            fmu.setInteger([vr[name]], [value])
        else:
            fmu.setReal([vr[name]], [float(value)])


def slave(model_description, unzipdir, vr, name, strain=False, callbacks=None, model="neo-hookean", **params):
    """An initialised co-simulation slave (fmpy FMU2Slave): the neo-Hookean test model, or with
    model="rve" the small RVE of RVE_PARAMS (keyword arguments override parameters)."""
    fmu = new_slave(model_description, unzipdir, name)
    fmu.instantiate(callbacks=callbacks)
    if model == "rve":
        set_parameters(fmu, vr, {**RVE_PARAMS, **params})
    else:
        set_parameters(fmu, vr, {"model": "neo-hookean", "neo_hookean.mu": MU, "neo_hookean.lambda": LAMBDA, **params})
    fmu.setBoolean([vr["strain_input"]], [strain])
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    return fmu


def vrs(vr, names):
    return [vr[n] for n in names]
