"""Helpers shared by the FMU tests."""
import numpy as np

MU = 800.0
LAMBDA = 1500.0
F_NAMES = [f"F[{i},{j}]" for i in range(1, 4) for j in range(1, 4)]
E_NAMES = [f"E[{i},{j}]" for i in range(1, 4) for j in range(1, 4)]
P_NAMES = [f"P[{i},{j}]" for i in range(1, 4) for j in range(1, 4)]
SIGMA_NAMES = [f"sigma[{i},{j}]" for i in range(1, 4) for j in range(1, 4)]
SAMPLE_F = np.array([[1.08, 0.04, -0.03], [0.02, 0.97, 0.05], [-0.01, 0.03, 1.12]])


def slave(model_description, unzipdir, vr, name, strain=False, callbacks=None):
    """An initialised neo-Hookean co-simulation slave (fmpy FMU2Slave)."""
    from fmpy.fmi2 import FMU2Slave

    fmu = FMU2Slave(
        guid=model_description.guid,
        unzipDirectory=unzipdir,
        modelIdentifier=model_description.coSimulation.modelIdentifier,
        instanceName=name,
    )
    fmu.instantiate(callbacks=callbacks)
    fmu.setString([vr["model"]], ["neo-hookean"])
    fmu.setReal([vr["neo_hookean.mu"], vr["neo_hookean.lambda"]], [MU, LAMBDA])
    fmu.setBoolean([vr["strain_input"]], [strain])
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    return fmu


def vrs(vr, names):
    return [vr[n] for n in names]
