"""Shared fixtures for the FMU tests (fmpy from PyPI is the independent FMI 2.0 importer).

The FMU is fmu/Homeostat.fmu, built by scripts/test-python.sh (or set HOMEOSTAT_FMU).
Tests of the FMI layer use the analytic neo-Hookean material point (model = "neo-hookean"), whose
stresses are known in closed form. Tests marked `rve_switch` take a `model` argument and run twice,
with the neo-Hookean model and with the RVE (model = "rve", the default model, on the small 40 um
RVE of helpers.RVE_PARAMS); the test ids end in [neo-hookean] or [rve] (-k matches marker names
too; -k "not neo" drops the neo-Hookean variants).
"""
import os
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


def pytest_configure(config):
    config.addinivalue_line("markers", "rve_switch: runs with the neo-Hookean test model and with the RVE (argument `model`)")


def pytest_generate_tests(metafunc):
    if metafunc.definition.get_closest_marker("rve_switch") is not None:
        from helpers import MODELS

        if "model" not in metafunc.fixturenames:
            raise pytest.UsageError(f"{metafunc.function.__name__} is marked rve_switch but takes no `model` argument")
        metafunc.parametrize("model", MODELS)


@pytest.fixture(scope="session")
def fmu_path():
    path = pathlib.Path(os.environ.get("HOMEOSTAT_FMU", ROOT / "fmu" / "Homeostat.fmu"))
    if not path.is_file():
        pytest.fail(f"{path} not found: run scripts/test-python.sh (cargo build --release; homeostat pack)")
    return str(path)


@pytest.fixture(scope="session")
def model_description(fmu_path):
    from fmpy import read_model_description

    return read_model_description(fmu_path)


@pytest.fixture(scope="session")
def unzipdir(fmu_path, tmp_path_factory):
    from fmpy import extract

    return extract(fmu_path, unzipdir=str(tmp_path_factory.mktemp("fmu")))


@pytest.fixture(scope="session")
def vr(model_description):
    return {v.name: v.valueReference for v in model_description.modelVariables}
