"""FMU tests with a custom logger (run in their own pytest process, see scripts/test-python.sh):
the FMU explains every rejected call through the host's logger, formatted with "%s"."""
import pytest
from fmpy.fmi1 import FMICallException
from ctypes import byref

from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)
from fmpy.logging import addLoggerProxy

MESSAGES = []


def _logger(env, instance_name, status, category, message):
    MESSAGES.append((instance_name.decode(), status, category.decode(), message.decode()))


# One callbacks struct for the whole process: fmpy's native proxy (which runs vsnprintf on the
# FMU's "%s" format, as C hosts do) keeps a single global Python callback.
CALLBACKS = fmi2CallbackFunctions()
CALLBACKS.logger = fmi2CallbackLoggerTYPE(_logger)
# the FMU never calls the memory callbacks (canNotUseMemoryManagementFunctions): pass NULLs, as fmusim does
CALLBACKS.allocateMemory = fmi2CallbackAllocateMemoryTYPE()
CALLBACKS.freeMemory = fmi2CallbackFreeMemoryTYPE()
addLoggerProxy(byref(CALLBACKS))


@pytest.fixture()
def callbacks():
    MESSAGES.clear()
    return CALLBACKS


def _slave(md, unzipdir, name):
    return FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier="homeostat", instanceName=name)


def test_rejections_are_logged_with_reasons(model_description, unzipdir, vr, callbacks):
    fmu = _slave(model_description, unzipdir, "logged")
    fmu.instantiate(callbacks=callbacks)
    with pytest.raises(FMICallException):
        fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.1)
    assert any("fmi2DoStep is not allowed in mode Instantiated" in m for _, _, _, m in MESSAGES)
    assert all(n == "logged" for n, _, _, _ in MESSAGES)
    fmu.setString([vr["model"]], ["neo-hookean"])
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    MESSAGES.clear()
    fmu.setReal([vr["F[1,1]"]], [float("nan")])
    with pytest.raises(FMICallException):
        fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.1)
    assert any(s == 3 and c == "logStatusError" and "F[1,1]" in m for _, s, c, m in MESSAGES)
    fmu.freeInstance()


def test_a_model_that_cannot_be_built_is_reported(model_description, unzipdir, callbacks):
    # The default model (the RVE) with a network file that does not exist.
    fmu = _slave(model_description, unzipdir, "rve")
    fmu.instantiate(callbacks=callbacks)
    fmu.setString([1002], ["/nonexistent/net.json"])
    fmu.enterInitializationMode()
    with pytest.raises(FMICallException):
        fmu.exitInitializationMode()
    assert any("network_file" in m for _, _, _, m in MESSAGES)
    fmu.freeInstance()


def test_debug_logging_categories(model_description, unzipdir, vr, callbacks):
    fmu = _slave(model_description, unzipdir, "debug")
    fmu.instantiate(callbacks=callbacks)
    fmu.setDebugLogging(True, ["logCalls"])
    fmu.setString([vr["model"]], ["neo-hookean"])
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.1)
    assert any(c == "logCalls" and "fmi2DoStep" in m for _, _, c, m in MESSAGES)
    with pytest.raises(FMICallException):
        fmu.setDebugLogging(True, ["noSuchCategory"])
    fmu.setDebugLogging(False, [])
    MESSAGES.clear()
    fmu.doStep(currentCommunicationPoint=0.1, communicationStepSize=0.1)
    assert MESSAGES == []
    fmu.terminate()
    fmu.freeInstance()


def test_wrong_guid_fails_instantiation_with_a_message(model_description, unzipdir, callbacks):
    fmu = FMU2Slave(guid="{not-the-guid}", unzipDirectory=unzipdir, modelIdentifier="homeostat", instanceName="guid")
    with pytest.raises(Exception):
        fmu.instantiate(callbacks=callbacks)
    assert any("GUID" in m for _, _, _, m in MESSAGES)


def test_an_unknown_scene_is_rejected_with_the_list_of_presets(model_description, unzipdir, vr, callbacks):
    from helpers import set_parameters, RVE_PARAMS

    fmu = _slave(model_description, unzipdir, "scene")
    fmu.instantiate(callbacks=callbacks)
    set_parameters(fmu, vr, {**RVE_PARAMS, "scene": "no_such_scene"})
    fmu.enterInitializationMode()
    with pytest.raises(FMICallException) as e:
        fmu.exitInitializationMode()
    assert e.value.status == 3
    errors = [m for _, s, _, m in MESSAGES if s == 3]
    assert any("no scene preset 'no_such_scene'" in m for m in errors), errors
    message = next(m for m in errors if "no_such_scene" in m)
    for preset in ("default", "passive_stiffness", "shear", "relaxation", "quasi_static"):
        assert preset in message, message
    # a missing scene file (a path, relative to resources/) is named too
    fmu.reset()
    MESSAGES.clear()
    set_parameters(fmu, vr, {**RVE_PARAMS, "scene": "scenes/missing.toml"})
    fmu.enterInitializationMode()
    with pytest.raises(FMICallException):
        fmu.exitInitializationMode()
    assert any("missing.toml" in m for _, s, _, m in MESSAGES if s == 3), MESSAGES
    fmu.freeInstance()
